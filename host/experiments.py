"""The paper's compliance experiments, run through the firmware (SITL) against the simulator: impulse, insertion.

Each experiment starts the native firmware in software-in-the-loop, sets its parameters over the serial protocol,
runs the same scripted disturbance with the compliant controller and with the controller off (hold) as the
baseline, and writes a PNG and a JSON of metrics beside the paper's numbers.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from host import weights_blob as wb
from host.commands import params_message, set_mode, upload_weights
from host.link import Link
from host.plant import Plane, Tube
from host.sim import load_config
from host.sitl import Sitl, Trace

PAPER = {
    "impulse": {"reduced_within_s": 0.2, "note": "mean tip force falls fast in the first 0.2 s, then approaches the "
                                                  "deadband asymptotically (Fig. 9)"},
    "insertion": {"contact_force_N": [5.0, 7.0], "seconds_above_N": {"6": 0.54, "7": 0.23, "8": 0.07},
                  "insertions": 10, "seconds": 90, "stage_speed_mm_s": 29.0},
}
RUNS = (("compliant", "compliant"), ("controller off", "hold"))  # (label, firmware mode) of each experiment's runs
SETTLE_S = 3.0  # compliant mode settles its offsets (model bias at rest) before the first disturbance


@dataclass
class Scripted(Trace):
    """A Trace whose disturbances (obstacles, stage) follow a schedule from `start` on, in seconds."""

    rate_hz: float = 100.0
    start: int | None = None
    robot: object = None

    def at(self, tick: int) -> float | None:
        return None if self.start is None or tick < self.start else (tick - self.start) / self.rate_hz


class BlockPushes(Scripted):
    """A block (a tilted wall) pushed to a line past first contact with the tip, held, withdrawn; 20 times."""

    def __init__(self, depths_mm, tip, rate_hz, push_s=0.1, hold_s=2.5, rest_s=1.5):
        super().__init__(rate_hz=rate_hz)
        self.depths = list(depths_mm)
        self.tip = np.asarray(tip, float)
        self.push_s, self.hold_s, self.rest_s = push_s, hold_s, rest_s
        self.period = push_s + hold_s + push_s + rest_s
        self.duration = self.period * len(self.depths)
        self._last = None

    def wall(self, k: int, depth: float) -> Plane:
        side = 1.0 if k % 2 == 0 else -1.0  # backwards and forwards: alternate sides of the tip
        c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
        normal = np.array([-side * c, 0.0, -s])
        point = self.tip - normal * (10.0 - depth)  # the tip disk's rim meets the wall at depth 0
        return Plane(tuple(point), tuple(normal))

    def depth(self, t: float) -> tuple[int, float]:
        k = int(t // self.period)
        if k >= len(self.depths):
            return k, -5.0
        u = t - k * self.period
        d = self.depths[k]
        if u < self.push_s:
            frac = u / self.push_s
        elif u < self.push_s + self.hold_s:
            frac = 1.0
        elif u < 2 * self.push_s + self.hold_s:
            frac = 1.0 - (u - self.push_s - self.hold_s) / self.push_s
        else:
            frac = 0.0
        return k, -5.0 + (d + 5.0) * frac  # starts 5 mm clear of the tip

    def inputs(self, tick):
        t = self.at(tick)
        if t is None:
            return None, None
        k, d = self.depth(t)
        key = (k, round(d, 4))
        if key != self._last:
            self.robot.set_obstacles([self.wall(k, d)] if d > -5.0 else [])
            self._last = key
        return None, None


class Insertions(Scripted):
    """The robot on its insertion stage, pushed into the curved tube and pulled out again, 10 times."""

    def __init__(self, rate_hz, depth_mm=80.0, speed_mm_s=29.0, cycles=10, cycle_s=9.0, hold_s=0.5):
        super().__init__(rate_hz=rate_hz)
        self.depth_mm, self.speed, self.cycles, self.cycle_s, self.hold_s = depth_mm, speed_mm_s, cycles, cycle_s, hold_s
        self.move_s = depth_mm / speed_mm_s
        self.duration = cycles * cycle_s

    def stage(self, t: float) -> float:
        k = int(t // self.cycle_s)
        if k >= self.cycles:
            return 0.0
        u = t - k * self.cycle_s
        if u < self.move_s:
            return self.speed * u
        if u < self.move_s + self.hold_s:
            return self.depth_mm
        if u < 2 * self.move_s + self.hold_s:
            return self.depth_mm - self.speed * (u - self.move_s - self.hold_s)
        return 0.0

    def inputs(self, tick):
        t = self.at(tick)
        return (0.0 if t is None else self.stage(t)), None


def _run(scenario: Scripted, rate_hz: int, mode: str, program=None, seed: int = 0, beta: float = 5.0,
         obstacles=(), blob: bytes | None = None, home_offset_mm=(0.0, 0.0, 0.0)) -> dict:
    """Run one scripted disturbance through paced SITL; returns per-tick arrays of ground truth and telemetry.

    mode: "compliant"; "hold", the baseline (settled in compliant mode like the compliant run, then the cables
    frozen); or "idle" at the home pose plus home_offset_mm (controller off, F_ext still computed).
    blob: weights to upload over the protocol first (default: the firmware's compiled-in ones)."""
    with Sitl(program, rate_hz=rate_hz, seed=seed, scenario=scenario, paced=True) as sitl:
        scenario.robot = sitl.robot
        if obstacles:
            sitl.robot.set_obstacles(list(obstacles))
        with Link(sitl.port) as link:
            sitl.attach(link)  # paced: every message lands in a known tick, so a run is deterministic
            link.handshake()
            if blob is not None:
                upload_weights(link, blob)
            home = sitl.robot.home_cables() + np.asarray(home_offset_mm)
            link.request(params_message(rate_hz, home, beta_mm_s_N=beta))
            set_mode(link, "idle" if mode == "idle" else "compliant")
            sitl.advance(int(SETTLE_S * rate_hz))
            if mode == "hold":
                set_mode(link, "hold")
            scenario.start = sitl.tick
            sitl.advance(int(scenario.duration * rate_hz) + 1)
            telemetry = link.telemetry_through(sitl.tick)
    rows = scenario.rows
    ticks = np.array([r[0] for r in rows])
    keep = ticks >= scenario.start
    f_ext = np.full((len(rows), 3), np.nan)
    by_tick = {t.tick - 1: t for t in telemetry}  # telemetry is sent after the tick counter advanced
    for i, tk in enumerate(ticks):
        t = by_tick.get(tk)
        if t is not None:
            f_ext[i] = np.array(t.f_ext_mN) / 1e3
    return {"t": (ticks[keep] - scenario.start) / rate_hz, "contact_N": np.array([r[3] for r in rows])[keep],
            "f_ext_N": f_ext[keep], "lambda_N": _model_lambda(blob)}


def _model_lambda(blob: bytes | None) -> np.ndarray:
    """The deadband of the model the firmware runs: the uploaded blob's, else the compiled-in one's."""
    return np.asarray(wb.check(blob if blob is not None else _default_blob()).lambda_mN) / 1e3


def _default_blob() -> bytes:
    return (Path(__file__).resolve().parent.parent / "firmware" / "weights" / "weights.bin").read_bytes()


def _impulse_curves(run: dict, scenario: BlockPushes, window_s: float = 2.0) -> np.ndarray:
    """Contact force after each impulse's onset: the first tick a cable's F_ext leaves the deadband (the paper's
    alignment), or first contact if F_ext never does."""
    rate = scenario.rate_hz
    n = int(window_s * rate)
    curves = []
    for k in range(len(scenario.depths)):
        a = int(round(k * scenario.period * rate))
        b = int(round((k * scenario.period + scenario.push_s + scenario.hold_s) * rate))
        seg = slice(a, b)
        over = np.where(np.any(np.abs(run["f_ext_N"][seg]) > run["lambda_N"], axis=1)
                        & (run["contact_N"][seg] > 0.05))[0]
        touch = np.where(run["contact_N"][seg] > 0.05)[0]
        onset = a + (over[0] if len(over) else (touch[0] if len(touch) else 0))
        c = run["contact_N"][onset:onset + n]
        curves.append(np.pad(c, (0, n - len(c))))
    return np.array(curves)


def impulse(out: Path, rate_hz: int = 100, program=None, seed: int = 0, impulses: int = 20,
            blob: bytes | None = None) -> dict:
    cfg = load_config()
    from host.sim import SimulatedRobot

    probe = SimulatedRobot(cfg, seed=seed, control_rate_hz=rate_hz)
    tip = probe.step(np.tile(probe.home_cables(), (int(rate_hz), 1))).tip[-1]
    depths = np.random.default_rng(seed).permutation(np.linspace(2.0, 10.0, impulses))  # varying intensity
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    results = {}
    for name, mode in RUNS:
        sc = BlockPushes(depths, tip, rate_hz)
        run = _run(sc, rate_hz, mode, program, seed, blob=blob)
        curves = _impulse_curves(run, sc)
        mean = curves.mean(0)
        t = np.arange(len(mean)) / rate_hz
        peak_i = int(np.argmax(mean))
        at = lambda s: float(np.interp(s, t, mean))  # noqa: E731
        half = np.where(mean[peak_i:] <= 0.5 * mean[peak_i])[0]
        results[name] = {"t_s": t.tolist(), "mean_tip_force_N": mean.tolist(), "peak_N": float(mean[peak_i]),
                         "peak_at_s": float(t[peak_i]), "force_at_0.2s_N": at(0.2), "force_at_1s_N": at(1.0),
                         "force_at_2s_N": at(t[-1]), "fraction_left_at_0.2s": at(0.2) / float(mean[peak_i]),
                         "seconds_to_half": float(t[peak_i + half[0]] - t[peak_i]) if len(half) else None,
                         "curves": curves.tolist()}
    metrics = {"experiment": "impulse", "rate_hz": rate_hz, "impulses": impulses,
               "depths_mm": [float(d) for d in depths], "paper": PAPER["impulse"],
               **{f"compliant_{m}": results["compliant"][m] for m in ("peak_N", "force_at_0.2s_N", "force_at_1s_N",
                                                                      "fraction_left_at_0.2s", "seconds_to_half")},
               "controller_off_force_at_1s_N": results["controller off"]["force_at_1s_N"],
               "controller_off_fraction_left_at_0.2s": results["controller off"]["fraction_left_at_0.2s"],
               "runs": {k: {m: v for m, v in r.items() if m != "curves"} for k, r in results.items()}}
    _plot_impulse(results, out, rate_hz)
    _write(out, metrics)
    return metrics


def insertion(out: Path, rate_hz: int = 100, program=None, seed: int = 0, cycles: int = 10,
              blob: bytes | None = None) -> dict:
    cfg = load_config()
    tube = Tube.from_config(cfg)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    results = {}
    for name, mode in RUNS:
        sc = Insertions(rate_hz, cycles=cycles)
        run = _run(sc, rate_hz, mode, program, seed, obstacles=[tube], blob=blob)
        f = run["contact_N"]
        t = run["t"]
        dt = 1.0 / rate_hz
        per = []
        for k in range(sc.cycles):
            window = (t >= k * sc.cycle_s) & (t < k * sc.cycle_s + 2 * sc.move_s + sc.hold_s)
            per.append({str(th): float((f[window] > th).sum() * dt) for th in (4, 5, 6, 7, 8, 10, 15)})
        above = {th: float(np.mean([p[th] for p in per])) for th in per[0]}
        touching = f > 0.5
        results[name] = {"seconds_above_N": above, "max_contact_N": float(f.max()),
                         "mean_contact_while_touching_N": float(f[touching].mean()) if touching.any() else 0.0,
                         "p90_contact_while_touching_N": float(np.percentile(f[touching], 90)) if touching.any() else 0.0,
                         "t_s": t.tolist(), "contact_N": f.tolist()}
    c = results["compliant"]
    metrics = {"experiment": "insertion", "rate_hz": rate_hz, "paper": PAPER["insertion"],
               "seconds_above_N": c["seconds_above_N"], "max_contact_N": c["max_contact_N"],
               "mean_contact_while_touching_N": c["mean_contact_while_touching_N"],
               "p90_contact_while_touching_N": c["p90_contact_while_touching_N"],
               "controller_off": {k: v for k, v in results["controller off"].items() if k not in ("t_s", "contact_N")}}
    _plot_insertion(results, out)
    _write(out, metrics)
    return metrics


def _write(out: Path, metrics: dict) -> None:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(metrics, indent=1) + "\n")


def _plot_impulse(results: dict, out: Path, rate_hz: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    for name, color in (("compliant", "tab:blue"), ("controller off", "tab:gray")):
        r = results[name]
        t = np.asarray(r["t_s"])
        for c in r["curves"]:
            ax.plot(t, c, color=color, lw=0.4, alpha=0.25)
        ax.plot(t, r["mean_tip_force_N"], color=color, lw=2, label=f"{name}: mean of {len(r['curves'])}")
    ax.axvline(0.2, color="k", ls=":", lw=1)
    ax.text(0.21, ax.get_ylim()[1] * 0.92, "0.2 s", fontsize=8)
    ax.set_xlabel("time after onset [s]")
    ax.set_ylabel("tip force on the block [N]")
    ax.set_title(f"Impulse response through the firmware (SITL, {rate_hz} Hz control), cf. paper Fig. 9", fontsize=9)
    ax.legend(fontsize=8)
    fig.savefig(Path(out).with_suffix(".png"), dpi=110)
    plt.close(fig)


def _plot_insertion(results: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(2, 1, figsize=(8, 6), constrained_layout=True)
    for name, color in (("compliant", "tab:blue"), ("controller off", "tab:gray")):
        r = results[name]
        ax.plot(r["t_s"], r["contact_N"], color=color, lw=0.7, label=name)
        th = sorted(r["seconds_above_N"], key=float)
        bx.plot([float(x) for x in th], [r["seconds_above_N"][x] for x in th], "o-", color=color, label=name)
    paper = PAPER["insertion"]["seconds_above_N"]
    bx.plot([float(x) for x in paper], list(paper.values()), "s--", color="tab:red", label="paper")
    ax.axhspan(5, 7, color="tab:red", alpha=0.1, label="paper: 5-7 N")
    ax.set_ylabel("contact force [N]")
    ax.set_xlabel("time [s]")
    ax.legend(fontsize=8)
    bx.set_xlabel("threshold [N]")
    bx.set_ylabel("time above, per insertion [s]")
    bx.set_yscale("symlog", linthresh=0.01)
    bx.legend(fontsize=8)
    ax.set_title("10 insertions into the curved tube through the firmware (SITL), cf. paper Fig. 11-12", fontsize=9)
    fig.savefig(Path(out).with_suffix(".png"), dpi=110)
    plt.close(fig)


COIN_N = 0.009 * 9.81  # a 9 g dollar coin
TIP_MATRIX = np.array([[0.0, -math.sqrt(3) / 2, math.sqrt(3) / 2], [1.0, -0.5, -0.5]])  # paper eq. (10) without alpha/2


class CoinLoads(Scripted):
    """Lateral tip loads of stacks of coins in `directions` directions, each held `on_s` after `off_s` unloaded.

    Stacks up to 20 coins (1.8 N): single coins (0.09 N) move the cables' tension by less than the model's error.
    """

    def __init__(self, rate_hz, coins=(2, 5, 10, 15, 20), directions=6, on_s=1.5, off_s=1.0):
        super().__init__(rate_hz=rate_hz)
        self.loads = [(k * COIN_N, 2 * math.pi * d / directions) for d in range(directions) for k in coins]
        self.on_s, self.off_s = on_s, off_s
        self.period = on_s + off_s
        self.duration = self.period * len(self.loads)

    def force(self, t: float) -> np.ndarray | None:
        k = int(t // self.period)
        if k >= len(self.loads) or t - k * self.period < self.off_s:
            return None
        f, angle = self.loads[k]
        return np.array([f * math.cos(angle), f * math.sin(angle), 0.0])

    def inputs(self, tick):
        t = self.at(tick)
        return None, (None if t is None else self.force(t))


def tip_calibration(out: Path, rate_hz: int = 100, program=None, seed: int = 0, poses: int = 4,
                    directions: int = 6, blob: bytes | None = None) -> dict:
    """Paper Sec. IV-C: known tip loads at several poses; fit alpha in F_tip = alpha/2 M T_ext (eq. 10).

    The controller is off (idle at each pose); T_ext is the firmware's F_ext averaged over the last second of each
    load, minus its average over the unloaded second before (the model's slow bias at rest is not the load's).
    """
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    poses = dict(list({"straight": (0.0, 0.0, 0.0), "toward cable 1": (2.0, -1.0, -1.0),
                       "toward cable 2": (-1.0, 2.0, -1.0), "toward cable 3": (-1.0, -1.0, 2.0)}.items())[:poses])
    true_f, est_f, labels = [], [], []
    for pose_name, delta in poses.items():
        sc = CoinLoads(rate_hz, directions=directions)
        run = _run(sc, rate_hz, "idle", program, seed, blob=blob, home_offset_mm=delta)
        for k, (f, angle) in enumerate(sc.loads):
            t0 = k * sc.period
            on = (run["t"] >= t0 + sc.period - 1.0) & (run["t"] < t0 + sc.period)  # the last second of the load
            off = (run["t"] >= t0) & (run["t"] < t0 + sc.off_s)
            t_ext = np.nanmean(run["f_ext_N"][on], axis=0) - np.nanmean(run["f_ext_N"][off], axis=0)
            true_f.append([f * math.cos(angle), f * math.sin(angle)])
            est_f.append(0.5 * TIP_MATRIX @ t_ext)
            labels.append(pose_name)
    true_f, est_f = np.array(true_f), np.array(est_f)
    mag_true, mag_est = np.linalg.norm(true_f, axis=1), np.linalg.norm(est_f, axis=1)
    alpha = float((mag_true * mag_est).sum() / (mag_est ** 2).sum())  # least squares through the origin
    resid = mag_true - alpha * mag_est
    r2 = float(1 - (resid ** 2).sum() / ((mag_true - mag_true.mean()) ** 2).sum())
    # direction: the external tension points away from the load (a push toward a cable slackens it)
    cos = np.sum(true_f * -est_f, axis=1) / np.maximum(mag_true * mag_est, 1e-12)
    metrics = {"experiment": "tip-calibration", "rate_hz": rate_hz, "paper_alpha": 1 / 3.04, "alpha": alpha,
               "one_over_alpha": 1 / alpha, "r2": r2, "loads": len(true_f), "coin_N": COIN_N,
               "median_direction_error_deg": float(np.degrees(np.median(np.arccos(np.clip(cos, -1, 1))))),
               "poses": list(poses)}
    _plot_calibration(mag_true, alpha * mag_est, labels, alpha, out)
    _write(out, metrics)
    return metrics


def _plot_calibration(true_n, est_n, labels, alpha, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4.5), constrained_layout=True)
    for name in dict.fromkeys(labels):
        sel = np.array(labels) == name
        ax.plot(true_n[sel], est_n[sel], "o", ms=4, alpha=0.7, label=name)
    top = max(true_n.max(), est_n.max()) * 1.1
    ax.plot([0, top], [0, top], "k--", lw=1)
    ax.set_xlabel("applied tip force [N] (9 g coins)")
    ax.set_ylabel("tip force from external tensions, alpha/2 |M T| [N]")
    ax.set_title(f"alpha = 1/{1 / alpha:.2f} (paper 1/3.04)", fontsize=9)
    ax.legend(fontsize=8)
    fig.savefig(Path(out).with_suffix(".png"), dpi=110)
    plt.close(fig)


def summary_line(m: dict) -> str:
    """One line per experiment, ours beside the paper's."""
    if m["experiment"] == "impulse":
        return (f"impulse @ {m['rate_hz']} Hz: mean peak {m['compliant_peak_N']:.2f} N, {100 * m['compliant_fraction_left_at_0.2s']:.0f} % "
                f"left at 0.2 s (controller off: {100 * m['controller_off_fraction_left_at_0.2s']:.0f} %); paper: reduced "
                f"within 0.2 s")
    if m["experiment"] == "insertion":
        a = m["seconds_above_N"]
        return (f"insertion @ {m['rate_hz']} Hz: time above 6/7/8 N {a['6']:.2f}/{a['7']:.2f}/{a['8']:.2f} s, max "
                f"{m['max_contact_N']:.1f} N (controller off: max {m['controller_off']['max_contact_N']:.1f} N); paper: "
                f"0.54/0.23/0.07 s, 5-7 N")
    return (f"tip calibration @ {m['rate_hz']} Hz: alpha = 1/{m['one_over_alpha']:.2f} (R^2 {m['r2']:.2f}, direction error "
            f"{m['median_direction_error_deg']:.0f} deg); paper: 1/3.04")
