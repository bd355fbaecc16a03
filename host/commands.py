"""Firmware operations over a Link that several commands share: weight upload, parameters, modes."""

from __future__ import annotations

import zlib

import numpy as np

from host import protocol_messages as pm
from host import weights_blob as wb
from host.link import Link, LinkError

CHUNK = 200  # bytes per upload_chunk (the schema's maximum)
MODES = {m.name.lower(): m for m in pm.Mode}


def upload_weights(link: Link, blob: bytes, activate: bool = True, progress=None,
                   check_first: bool = True) -> wb.BlobInfo | None:
    """Check the blob locally, send it in acknowledged chunks, commit (the firmware verifies it) and activate.

    check_first=False skips the local check, so tests can see the firmware refuse a damaged blob itself.
    """
    info = wb.check(blob) if check_first else None
    link.request(pm.UploadBegin(size=len(blob), crc32=zlib.crc32(blob)))
    for offset in range(0, len(blob), CHUNK):
        link.request(pm.UploadChunk(offset=offset, data=blob[offset:offset + CHUNK]))
        if progress:
            progress(min(len(blob), offset + CHUNK), len(blob))
    link.request(pm.UploadCommit())
    if activate:
        link.request(pm.UploadActivate())
        hello = link.handshake()
        if info is not None and bytes(hello.model_id) != info.model_id:
            raise LinkError("the firmware reports another model after activation")
    return info


def set_mode(link: Link, mode: str | int) -> None:
    if isinstance(mode, str):
        if mode not in MODES:
            raise LinkError(f"unknown mode '{mode}'; choose from {', '.join(MODES)}")
        mode = MODES[mode]
    link.request(pm.SetMode(mode=int(mode)))


def params_message(rate_hz: float, home_mm, beta_mm_s_N: float = 5.0, max_speed_mm_s: float = 20.0,
                   q_range_mm=(0.0, 60.0), max_tension_N: float = 65.0, deadline_s: float = 0.2,
                   telemetry_divider: int = 1, boot_mode: str = "idle", lambda_N=(0.0, 0.0, 0.0),
                   save: bool = False, overrun_limit: int = 10, slack_N: float = 0.5) -> pm.SetParams:
    """A set_params in engineering units (mm, N, s); λ = 0 keeps the model's deadband; overrun_limit: control
    overruns (ticks that started late) before a fault, 0 for never; slack_N: a cable below it for 50 ms is reported
    slack, 0 for never."""
    from host.fixedpoint import control_gain_q16

    return pm.SetParams(
        lambda_mN=tuple(int(round(v * 1000)) for v in lambda_N), beta_gain_q16=control_gain_q16(beta_mm_s_N, rate_hz),
        max_step_nm=int(round(max_speed_mm_s * 1e6 / rate_hz)), q_min_nm=int(round(q_range_mm[0] * 1e6)),
        q_max_nm=int(round(q_range_mm[1] * 1e6)), home_nm=tuple(int(round(v * 1e6)) for v in np.asarray(home_mm)),
        max_tension_mN=int(round(max_tension_N * 1000)), deadline_ticks=max(1, int(round(deadline_s * rate_hz))),
        telemetry_divider=telemetry_divider, boot_mode=int(MODES[boot_mode]), save=int(save),
        overrun_limit=overrun_limit, slack_mN=int(round(slack_N * 1000)))


def board_region(hello: pm.HelloReply) -> dict | None:
    """The running model's training region as the board reports it (hello_reply); None when it is unbounded or the
    board runs no model."""
    if hello.hidden == 0:
        return None
    return wb.region_from_bounds(hello.region_lo_nm, hello.region_hi_nm)


def fault_names(faults: int) -> str:
    """The set fault and report bits by name ("slack,region"), "-" when none."""
    names = [f.name.lower() for f in pm.Fault if faults & f]
    return ",".join(names) or "-"


def outside_region(hello: pm.HelloReply, pose_mm, what: str) -> str | None:
    """One line when a pose (mm) lies outside the running model's training region (from hello_reply), else None."""
    from host.region import describe_outside

    return describe_outside(board_region(hello), np.asarray(pose_mm, float), what)


def region_warning(link: Link, home_mm=None, compliant: bool = True) -> str | None:
    """One line when the pose compliant mode would start from lies outside the running model's training region.

    compliant: the pose is the board's current command (where compliant mode takes its setpoint), from the next
    telemetry; without telemetry, or when not entering compliant mode, the home pose just set (home_mm). The
    firmware's guard would hold the controller there; the warning says so before it runs.
    """
    if board_region(link.hello) is None:
        return None
    if compliant:
        try:
            pose = np.asarray(link.wait_telemetry(2, timeout=1.0)[-1].command_nm, float) / 1e6
            return outside_region(link.hello, pose, "the compliant setpoint")
        except LinkError:  # the board sends no telemetry (telemetry_divider 0)
            pass
    return None if home_mm is None else outside_region(link.hello, home_mm, "the home pose")
