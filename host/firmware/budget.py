"""The firmware's instruction budget on a Cortex-M4: `host bench firmware`.

Counts, in the emulator of host/firmware/cortex_m.py, the instructions of the QEMU image's code (the same sources and
flags as the boards) for one 20 kHz sample and one control tick, for each LSTM size; then the share of a 168 MHz
core that 1 kHz control takes, counting one cycle per instruction (a lower bound: loads and SMLALD take 1-3).
The pipeline's commands are also checked against the Python specification, so the counts are of code that
computes the right numbers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from host import limits
from host.fixedpoint import spec as fx
from host.fixedpoint import blob as wb
from host.protocol.commands import params_message
from host.firmware.cortex_m import CortexM4
from host.firmware.pio import ROOT, compiled_weights_dir, env_for

CLOCK_HZ = 168_000_000
# tick: LSTM-64 step, its deadband head and the controller with both guards (25 000 before the head); the
# six-cable build (two segments): 30 000 per tick and at most twice the three-cable figure per sample
GOALS = {"tick": 26_000, "sample": 150, "flash": 96 * 1024, "ram": 32 * 1024, "tick_6": 30_000,
         "sample_6_over_3": 2.0, "cpu_1khz": 0.25}
DEFAULT_BLOBS = {64: ROOT / "firmware" / "weights" / "weights.bin",
                 32: ROOT / "models" / "lstm32-weights" / "weights.bin"}
# the six-cable images' model (the two-segment robot's, compiled into them by platformio.ini's [six_cables])
SIX_CABLE_WEIGHTS = compiled_weights_dir(6)


def _median(values) -> int:
    return int(np.median(values))


def count_model(cm: CortexM4, blob: bytes, ticks: int = 6, seed: int = 0) -> dict:
    """Instruction counts for one blob; raises if the emulated pipeline disagrees with the specification."""
    rng = np.random.default_rng(seed)
    info = wb.check(blob)
    addr = cm.put(0, blob)
    rate = info.model_rate_hz or 100
    n = info.cables
    # the simulator's nominal amplifier (50 counts per N from 200 counts) and the host's default parameters
    gain, offset = np.full(n, round((1000 / 50) * (1 << fx.GAIN_FRAC))), np.full(n, 200 << fx.FILTER_FRAC)
    p = params_message(rate, np.full(n, limits.HOME_NM / 1e6))
    # lambda 0: the shipped setting, the model's own deadband of each tick (its head; the fixed one for a blob without)
    control = {"lambda_mN": np.zeros(n, np.int64), "gain_q16": p.beta_gain_q16,
               "max_step_nm": p.max_step_nm, "q_min_nm": p.q_min_nm, "q_max_nm": p.q_max_nm}
    words = np.concatenate([gain, offset, control["lambda_mN"],
                            [control[k] for k in ("gain_q16", "max_step_nm", "q_min_nm", "q_max_nm")]])
    hidden, _ = cm.call("tc_bench_init", addr, len(blob), rate, cm.put(50_000, words.astype("<i4").tobytes()))
    if hidden != info.hidden:
        raise RuntimeError(f"the image did not boot LSTM-{info.hidden} into compliant mode (got {hidden})")
    raw = rng.integers(900, 1300, size=(ticks, 20, n)).astype("<u2")
    setpoints = (limits.HOME_NM + rng.integers(-2_000_000, 2_000_000, size=(ticks, n))).astype("<i4")
    setpoints[0] = limits.HOME_NM  # the pipelines start from the home pose
    sample, app_tick, step, control_only = [], [], [], []
    out_addr = cm.put(60_200, bytes(4 * n))
    commands = []
    for t in range(ticks):
        for s in range(raw.shape[1]):
            sample.append(cm.call("tc_bench_app_sample", cm.put(60_000, raw[t, s].tobytes()))[1])
            cm.call("tc_bench_pipeline_sample", cm.put(60_000, raw[t, s].tobytes()))
        app_tick.append(cm.call("tc_bench_app_tick")[1])
        step.append(cm.call("tc_bench_pipeline_tick", cm.put(60_100, setpoints[t].tobytes()), 1, out_addr)[1])
        commands.append(np.frombuffer(cm.get(out_addr, 4 * n), "<i4").copy())
    for _ in range(3):
        control_only.append(cm.call("tc_bench_pipeline_tick", cm.put(60_100, setpoints[-1].tobytes()), 0, out_addr)[1])
    ref = fx.run_pipeline(wb.unpack(blob), setpoints.astype(np.int64), raw, gain, offset, control, True)
    if not np.array_equal(ref["command_nm"], np.array(commands)):
        raise RuntimeError("the emulated Cortex-M4 pipeline disagrees with host/fixedpoint/spec.py")
    return {"hidden": info.hidden, "cables": n, "model_rate_hz": rate,
            "macs": 4 * info.hidden * (info.hidden + n) + 32 * info.hidden + 2 * 32 * n,
            "sample": _median(sample), "model_step_and_control": _median(step),
            "control_only": _median(control_only), "app_tick": _median(app_tick)}


def bench_firmware(elf: str | Path | None = None, blobs: dict | None = None) -> dict:
    from host.firmware.xbuild import BOARD_ENVS, build

    if elf is None:
        elf = build("qemu_netduinoplus2").elf
    blobs = blobs or {h: p for h, p in DEFAULT_BLOBS.items() if Path(p).exists()}
    rows = []
    for hidden in sorted(blobs):
        cm = CortexM4(elf)  # a fresh image per model: no state carried over
        rows.append(count_model(cm, Path(blobs[hidden]).read_bytes()))
    six = SIX_CABLE_WEIGHTS / "weights.bin"
    if six.exists():
        elf6 = build(env_for("qemu_netduinoplus2", 6)).elf
        rows.append(count_model(CortexM4(elf6), six.read_bytes()))
    for r in rows:
        per_ms = 20 * r["sample"] + r["app_tick"]
        r["per_1khz_tick_total"] = per_ms
        r["cpu_share_1khz"] = per_ms * 1000 / CLOCK_HZ
        r["instructions_per_mac"] = r["model_step_and_control"] / r["macs"]
        # a 1 kHz loop steps the model at its training rate only (F_int held in between)
        without_model = r["app_tick"] - (r["model_step_and_control"] - r["control_only"])
        divider = max(1, 1000 // r["model_rate_hz"])
        r["per_1khz_ms_average"] = 20 * r["sample"] + without_model + (r["app_tick"] - without_model) / divider
    images = {}
    for env in BOARD_ENVS:
        im = build(env)
        images[env] = {"flash": im.flash, "ram": im.ram}
        if six.exists():
            im = build(env_for(env, 6))
            images[env_for(env, 6)] = {"flash": im.flash, "ram": im.ram}
    return {"benchmark": "firmware", "clock_hz": CLOCK_HZ, "goals": GOALS, "models": rows, "images": images,
            "counting": "executed Cortex-M4 instructions in unicorn; one cycle each for the CPU share (lower bound)"}


def print_budget(result: dict) -> None:
    goals = result["goals"]
    header = f"{'model':<8} {'cables':>6} {'sample':>7} {'LSTM+ctrl':>10} {'ctrl only':>10} {'app tick':>9} " \
             f"{'1 ms total':>11} {'CPU @1kHz':>10} {'instr/MAC':>9} {'1 ms avg*':>10}"
    print(header)
    for r in result["models"]:
        print(f"LSTM-{r['hidden']:<3} {r.get('cables', 3):>6} {r['sample']:>7} {r['model_step_and_control']:>10} "
              f"{r['control_only']:>10} {r['app_tick']:>9} {r['per_1khz_tick_total']:>11} "
              f"{100 * r['cpu_share_1khz']:>9.1f}% {r['instructions_per_mac']:>9.2f} {r['per_1khz_ms_average']:>10.0f}")
    print("* per ms at 1 kHz with the model stepping at its training rate, the firmware's default")
    print(f"goals: sample <= {goals['sample']}, LSTM-64 + control <= {goals['tick']} instructions "
          f"(25 % of 168 MHz at 1 kHz); six cables: <= {goals.get('tick_6')} per tick, per sample <= "
          f"{goals.get('sample_6_over_3')}x the three-cable figure")
    for env, im in result["images"].items():
        print(f"{env}: flash {im['flash']} B (goal <= {goals['flash']}), RAM {im['ram']} B (goal <= {goals['ram']})")
