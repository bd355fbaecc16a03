"""Firmware operations over a Link that several commands share: weight upload, parameters, modes."""

from __future__ import annotations

import zlib

import numpy as np

from host import limits
from host.protocol import messages as pm
from host.fixedpoint import blob as wb
from host.protocol.link import Link, LinkError

CHUNK = 200  # bytes per upload_chunk (the schema's maximum)
MODES = {m.name.lower(): m for m in pm.Mode}
# the firmware's limits and defaults (host/limits.py, from messages.toml) in the host's units
RAMP_SPEED_MM_S = limits.RAMP_SPEED_NM_S / 1e6  # the firmware's idle move to home, at most the speed limit
DEFAULT_SPEED_MM_S = limits.MAX_SPEED_NM_S / 1e6
DEFAULT_TRAVEL_MM = (limits.TRAVEL_MIN_NM / 1e6, limits.TRAVEL_MAX_NM / 1e6)
MAX_TENSION_N = limits.MAX_TENSION_MN / 1e3  # the safe limit's default and the firmware's ceiling
DEFAULT_DEADLINE_S = limits.DEADLINE_MS / 1e3
DEFAULT_SLACK_N = limits.SLACK_MN / 1e3
MAX_SPEED_MM_S = 1000.0  # the largest speed limit params_message accepts: far above any servo's


def board_mode(link: Link) -> str:
    """The board's mode by name, as it answers now (a handshake: telemetry in flight may be older)."""
    mode = link.handshake().mode
    return pm.Mode(mode).name.lower() if mode in pm.Mode._value2member_map_ else str(mode)


def refusal(link: Link, message, status: pm.Status, doing: str) -> LinkError:
    """One line saying why the board refused `message` (`doing`: "uploading", "saving the parameters", ...)."""
    if status == pm.Status.BUSY:  # it writes flash; an erase stalls the board's CPU, so only in idle or fault
        return LinkError(f"the board is in {board_mode(link)} mode: switch it to idle (host run idle --port "
                         f"{link.name}) before {doing}")
    if status == pm.Status.UNCALIBRATED:
        return LinkError("the board's gauges were never calibrated nor tared, so it reads no tension of this robot: "
                         f"run host calibrate gauges --port {link.name} (or host tare --port {link.name} with the "
                         "cables unloaded) before compliant mode")
    if status == pm.Status.NO_HOME:
        return LinkError("the board has no home pose stored, so its servos are off: set one first (host run idle "
                         f"--port {link.name} --home A,B,C --save, the take-up in mm each cable is parked at)")
    return LinkError(f"firmware refused {type(message).__name__}: {status.name.lower()}")


def request(link: Link, message, doing: str) -> None:
    """link.request with the board's refusals as one clear line (see refusal)."""
    status = link.request(message, check=False)
    if status != pm.Status.OK:
        raise refusal(link, message, status, doing)


def upload_weights(link: Link, blob: bytes, activate: bool = True, progress=None,
                   check_first: bool = True) -> wb.BlobInfo | None:
    """Check the blob locally, send it in acknowledged chunks, commit (the firmware verifies it) and activate.

    check_first=False skips the local check, so tests can see the firmware refuse a damaged blob itself.
    """
    info = wb.check(blob) if check_first else None
    request(link, pm.UploadBegin(size=len(blob), crc32=zlib.crc32(blob)), "uploading")
    for offset in range(0, len(blob), CHUNK):
        request(link, pm.UploadChunk(offset=offset, data=blob[offset:offset + CHUNK]), "uploading")
        if progress:
            progress(min(len(blob), offset + CHUNK), len(blob))
    request(link, pm.UploadCommit(), "uploading")
    if activate:
        request(link, pm.UploadActivate(), "activating the upload")
        hello = link.handshake()
        if info is not None and bytes(hello.model_id) != info.model_id:
            raise LinkError("the firmware reports another model after activation")
    return info


def set_mode(link: Link, mode: str | int) -> None:
    if isinstance(mode, str):
        if mode not in MODES:
            raise LinkError(f"unknown mode '{mode}'; choose from {', '.join(MODES)}")
        mode = MODES[mode]
    request(link, pm.SetMode(mode=int(mode)), f"entering {pm.Mode(int(mode)).name.lower()} mode")


def check_motion(home_mm, q_range_mm, max_speed_mm_s) -> None:
    """ValueError (one line) unless the motion settings make sense: travel min < max (mm, min >= 0), each cable's
    home inside it (home_mm None: not checked), a speed limit in (0, MAX_SPEED_MM_S] mm/s."""
    lo, hi = (float(v) for v in q_range_mm)
    if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 <= lo < hi):
        raise ValueError(f"travel must be MIN,MAX in mm with 0 <= MIN < MAX, not {lo:g},{hi:g}")
    if hi > 2000.0:  # int32 nm: far beyond any servo's travel, and beyond what the firmware can represent
        raise ValueError(f"travel maximum {hi:g} mm is beyond any servo's reach")
    if not (np.isfinite(max_speed_mm_s) and 0.0 < max_speed_mm_s <= MAX_SPEED_MM_S):
        raise ValueError(f"speed must be above 0 and at most {MAX_SPEED_MM_S:g} mm/s, not {max_speed_mm_s:g}")
    if home_mm is None:  # not known yet (a board's own, read later)
        return
    home = np.asarray(home_mm, float).reshape(-1)
    if not 1 <= home.size <= max(pm.CABLE_COUNTS) or not np.all(np.isfinite(home)):
        raise ValueError("home must be a take-up in mm per cable")
    outside = [k for k in range(home.size) if not lo <= home[k] <= hi]
    if outside:
        raise ValueError(f"the home of cable {', '.join(str(k + 1) for k in outside)} "
                         f"({', '.join(f'{home[k]:g}' for k in outside)} mm) lies outside the travel "
                         f"{lo:g}..{hi:g} mm")


def board_home(link: Link) -> np.ndarray | None:
    """The home pose (mm) a board holds, when it shows one: idle with its servos on at home (telemetry's command is
    then its home); else None (another mode, still ramping, or no home at all)."""
    try:
        t = link.wait_telemetry(1, timeout=1.0)[-1]
    except LinkError:
        return None
    if t.mode != pm.Mode.IDLE or t.servo != pm.Servo.ON:
        return None
    return np.asarray(t.command_nm, float) / 1e6


def wait_at_home(link: Link, home_mm, speed_mm_s: float) -> None:
    """After a new home in idle: wait until the board's ramp (RAMP_SPEED_MM_S, at most speed_mm_s) has got there,
    so a mode entered next starts from the home pose and not from half-way. home_mm None: the board's own home,
    wherever it is (allowing for a ramp across 60 mm). Needs telemetry."""
    import time

    speed = min(RAMP_SPEED_MM_S, speed_mm_s)
    frame = link.wait_telemetry(1, timeout=2.0)[-1]
    distance = DEFAULT_TRAVEL_MM[1] - DEFAULT_TRAVEL_MM[0] if home_mm is None else \
        float(np.max(np.abs(np.asarray(home_mm, float) - np.asarray(frame.command_nm, float) / 1e6)))
    deadline = time.monotonic() + 2.0 + 1.5 * distance / speed
    while frame.servo == pm.Servo.RAMP:
        if time.monotonic() > deadline:
            raise LinkError(f"the board did not reach its home pose ({distance:.1f} mm away at {speed:g} mm/s)")
        frame = link.wait_telemetry(1, timeout=max(0.1, deadline - time.monotonic()))[-1]


BETA_MM_S_N = limits.BETA_UM_S_PER_N / 1e3  # the deadband law's gain (paper eq. 8): cable speed per newton past lambda


def telemetry_frame_bytes(cables: int) -> int:
    """The most bytes a telemetry frame of a board of `cables` takes on the wire: type, seq, payload and CRC, COBS's
    overhead byte per 254 and the delimiter (90 for three cables, 156 for six)."""
    decoded = 2 + pm.Telemetry._fixed(cables).size + 2
    return decoded + -(-decoded // 254) + 1


def telemetry_divider_for(rate_hz: float, cables: int, baud: int = pm.LINK_BAUD) -> int:
    """The smallest telemetry divider whose frames fit the link (8N1: baud / 10 bytes a second) at `rate_hz`: 1 for
    three cables up to 1 kHz (90 % of 921600 baud), 2 for six at 1 kHz (their 156 kB/s would not fit), so a board
    decimates its telemetry on purpose rather than losing frames."""
    per_second = baud / 10.0
    return max(1, -(-int(round(telemetry_frame_bytes(cables) * rate_hz)) // int(per_second)))


def setpoint_ticks_per_frame(cables: int) -> int:
    """Whole ticks of setpoints one frame carries for a board of `cables` (20 for three, 10 for six)."""
    return (pm.Setpoints.MAX_PAYLOAD - 5) // (4 * cables)  # less first_tick (u32) and the bytes' length (u8)


def params_message(rate_hz: float, home_mm, beta_mm_s_N: float = BETA_MM_S_N,
                   max_speed_mm_s: float = DEFAULT_SPEED_MM_S, q_range_mm=DEFAULT_TRAVEL_MM,
                   max_tension_N: float = MAX_TENSION_N, deadline_s: float = DEFAULT_DEADLINE_S,
                   telemetry_divider: int | None = None, boot_mode: str = "idle", lambda_N=None,
                   save: bool = False, overrun_limit: int = limits.OVERRUN_LIMIT,
                   slack_N: float = DEFAULT_SLACK_N) -> pm.SetParams:
    """A set_params in engineering units (mm, N, s); λ = 0 keeps the model's deadband; overrun_limit: control
    overruns (ticks that started late) before a fault, 0 for never; slack_N: a cable below it for SLACK_MS is reported
    slack, 0 for never. home_mm: per cable; q_range_mm: the travel (min, max) every command is kept in;
    max_speed_mm_s: the speed limit of the compliant controller and of idle's move home (check_motion: ValueError
    on settings that make no sense). The message is sized by home_mm's cables; lambda_N None: 0 for each, one
    value: it for each. telemetry_divider None: every tick's frame where the link carries them, else the fewest
    skipped that fit (telemetry_divider_for)."""
    from host.fixedpoint.spec import control_gain_q16

    check_motion(home_mm, q_range_mm, max_speed_mm_s)
    if not (np.isfinite(max_tension_N) and 0.0 < max_tension_N <= MAX_TENSION_N):
        raise ValueError(f"the safe tension must be above 0 and at most {MAX_TENSION_N:g} N (the firmware's ceiling), "
                         f"not {max_tension_N:g}")
    if not (np.isfinite(slack_N) and 0.0 <= slack_N < max_tension_N):
        raise ValueError(f"the slack threshold must be 0 (never) or more, below the safe tension, not {slack_N:g} N")
    if not deadline_s > 0:
        raise ValueError(f"the command deadline must be above 0 s, not {deadline_s:g}")

    n = np.asarray(home_mm).size
    lambda_N = np.zeros(n) if lambda_N is None else np.asarray(lambda_N, float).reshape(-1)
    if lambda_N.size == 1:  # one deadband for every cable
        lambda_N = np.full(n, lambda_N[0])
    if lambda_N.size != n:
        raise ValueError(f"a deadband per cable: {n} values, not {np.size(lambda_N)}")
    unset = (0,) * n  # the gauge group, which this message leaves alone
    if telemetry_divider is None:
        telemetry_divider = telemetry_divider_for(rate_hz, n)
    return pm.SetParams(
        lambda_mN=tuple(int(round(v * 1000)) for v in lambda_N), beta_gain_q16=control_gain_q16(beta_mm_s_N, rate_hz),
        max_step_nm=int(round(max_speed_mm_s * 1e6 / rate_hz)), q_min_nm=int(round(q_range_mm[0] * 1e6)),
        q_max_nm=int(round(q_range_mm[1] * 1e6)), home_nm=tuple(int(round(v * 1e6)) for v in np.asarray(home_mm)),
        max_tension_mN=int(round(max_tension_N * 1000)), deadline_ticks=max(1, int(round(deadline_s * rate_hz))),
        telemetry_divider=telemetry_divider, boot_mode=int(MODES[boot_mode]), save=int(save),
        overrun_limit=overrun_limit, slack_mN=int(round(slack_N * 1000)),
        groups=int(pm.ParamGroup.MOTION),  # the board keeps its gauge calibration (host/board/gauges.py sets that)
        gauge_gain_q16=unset, gauge_offset_q16=unset, rail_low_counts=unset, rail_high_counts=unset)


def gauge_q16(counts_per_N, zero_counts) -> tuple[tuple, tuple]:
    """(gain_q16, offset_q16) per cable as set_params carries them, from counts per N and zero readings in counts;
    ValueError where the board cannot hold them."""
    from host.fixedpoint import spec as fx

    gain = tuple(int(round(1000.0 / float(c) * 65536)) for c in counts_per_N)
    offset = tuple(int(round(float(z) * 65536)) for z in zero_counts)
    limit = fx.ADC_MAX << fx.FILTER_FRAC  # the firmware's bound on an offset
    if any(g <= 0 or g > 2 ** 31 - 1 for g in gain) or any(abs(o) > limit for o in offset):
        raise ValueError("the calibration is beyond what the board can hold: a gain of more than 0.03 counts per N "
                         "and a zero within the converter's range are needed")
    return gain, offset


def gauge_message(gain_q16, offset_q16, rail_low, rail_high, save: bool) -> pm.SetParams:
    """A set_params of the gauge group alone: the board keeps its motion settings, in force and stored."""
    unset = (0,) * len(gain_q16)  # the motion group, which this message leaves alone
    return pm.SetParams(groups=int(pm.ParamGroup.GAUGES), lambda_mN=unset, home_nm=unset,
                        gauge_gain_q16=tuple(int(v) for v in gain_q16),
                        gauge_offset_q16=tuple(int(v) for v in offset_q16),
                        rail_low_counts=tuple(int(v) for v in rail_low),
                        rail_high_counts=tuple(int(v) for v in rail_high), save=int(save))


def plant_limits(plant) -> dict:
    """params_message's travel and safe tension for the robot behind the firmware, from its PlantLimits (the
    firmware's defaults where it states none; the safe tension never above the firmware's ceiling)."""
    stated = plant.limits
    if stated is None:
        return {"q_range_mm": DEFAULT_TRAVEL_MM, "max_tension_N": MAX_TENSION_N}
    return {"q_range_mm": tuple(float(v) for v in stated.travel_mm),
            "max_tension_N": min(float(stated.max_safe_tension_N), MAX_TENSION_N)}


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
    from host.data.region import describe_outside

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
