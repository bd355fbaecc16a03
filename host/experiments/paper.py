"""The paper's compliance experiments, run through the firmware (SITL) against the simulator: impulse, insertion,
tip calibration.

Each run starts the native firmware in software-in-the-loop (power-on), sets its parameters over the serial
protocol, switches the mode and starts the scripted disturbance at once: no settling time, so whatever the model
does at start-up is part of the result, as on a robot. Impulse and insertion run with the compliant controller and
with the controller off (hold) as the baseline. `run` repeats an experiment over seeds and reports the mean and
spread of every headline figure, writing a PNG and a JSON beside the paper's numbers.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from host.fixedpoint import blob as wb
from host.protocol.commands import BETA_MM_S_N, params_message, set_mode, upload_weights
from host.protocol.link import Link
from host.plant import Bar, Plane, Tube, cables_of
from host.sim import load_config
from host.firmware.sitl import Sitl, Trace

PAPER = {
    "impulse": {"reduced_within_s": 0.2, "note": "mean tip force falls fast in the first 0.2 s, then approaches the "
                                                  "deadband asymptotically (Fig. 9)"},
    "insertion": {"contact_force_N": [5.0, 7.0], "seconds_above_N": {"6": 0.54, "7": 0.23, "8": 0.07},
                  "insertions": 10, "seconds": 90, "stage_speed_mm_s": 29.0},
}
PAPER_INSERTION_DEPTH_MM = 80.0  # how far the paper's stage pushes into its tube of one bend
RUNS = (("compliant", "compliant"), ("controller off", "hold"))  # (label, firmware mode) of each experiment's runs
TOUCH_N = 0.05  # contact force above which the tip counts as touching the block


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

    def __init__(self, depths_mm, tip, rate_hz, push_s=0.1, hold_s=2.5, rest_s=1.5, disk_radius_mm=10.0):
        super().__init__(rate_hz=rate_hz)
        self.depths = list(depths_mm)
        self.tip = np.asarray(tip, float)
        self.disk_radius = float(disk_radius_mm)
        self.push_s, self.hold_s, self.rest_s = push_s, hold_s, rest_s
        self.period = push_s + hold_s + push_s + rest_s
        self.duration = self.period * len(self.depths)
        self._last = None

    def wall(self, k: int, depth: float) -> Plane:
        side = 1.0 if k % 2 == 0 else -1.0  # backwards and forwards: alternate sides of the tip
        c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
        normal = np.array([-side * c, 0.0, -s])
        point = self.tip - normal * (self.disk_radius - depth)  # the tip disk's rim meets the wall at depth 0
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


class BarPushes(BlockPushes):
    """The same schedule with a bar (host.plant.Bar) across the robot instead of a wall: pressed on one disk (a
    segment's end, `disk` its centre) from alternate sides, it pushes that segment's end alone."""

    def __init__(self, depths_mm, disk, rate_hz, disk_radius_mm, bar_radius_mm=3.0, **timing):
        super().__init__(depths_mm, disk, rate_hz, disk_radius_mm=disk_radius_mm, **timing)
        self.bar_radius = float(bar_radius_mm)

    def wall(self, k: int, depth: float) -> Bar:
        side = 1.0 if k % 2 == 0 else -1.0
        gap = self.disk_radius + self.bar_radius - depth  # the disk's rim meets the bar at depth 0
        return Bar(tuple(self.tip + np.array([side * gap, 0.0, 0.0])), (0.0, 1.0, 0.0), self.bar_radius)


class Insertions(Scripted):
    """The robot on its insertion stage, pushed into the curved tube and pulled out again, 10 times."""

    def __init__(self, rate_hz, depth_mm=None, speed_mm_s=29.0, cycles=10, cycle_s=9.0, hold_s=0.5):
        depth_mm = PAPER_INSERTION_DEPTH_MM if depth_mm is None else depth_mm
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


def _run(scenario: Scripted, rate_hz: int, mode: str, program=None, seed: int = 0, beta: float = BETA_MM_S_N,
         obstacles=(), blob: bytes | None = None, home_offset_mm=0.0, config=None,
         lambda_N=None, plant=None) -> dict:
    """Run one scripted disturbance through paced SITL from power-on; returns per-tick arrays of ground truth and
    telemetry.

    mode: "compliant"; "hold", the baseline (the cables frozen at the power-on pose); or "idle" at the home pose
    plus home_offset_mm (controller off, F_ext still computed). The scenario starts in the tick after the mode is
    set. blob: weights to upload over the protocol first (default: the firmware's compiled-in ones).
    config: the robot (default: the default robot). lambda_N: a deadband per cable (N) instead of the model's.
    plant: a function seed -> Plant (a host.plant.AnalogGauges) behind the firmware instead of the simulated
    robot of `config`; it must honour what the scenario does (obstacles, tip forces, the stage)."""
    robot = plant(seed) if plant is not None else None
    with Sitl(program, rate_hz=rate_hz, seed=seed, config=None if robot else config, scenario=scenario, paced=True,
              plant=robot) as sitl:
        scenario.robot = sitl.robot
        if obstacles:
            sitl.robot.set_obstacles(list(obstacles))
        with Link(sitl.port) as link:
            sitl.attach(link)  # paced: every message lands in a known tick, so a run is deterministic
            link.handshake()
            if blob is not None:
                upload_weights(link, blob)
            home = sitl.robot.home_cables() + np.asarray(home_offset_mm)
            # every tick's telemetry (SITL's pty has no line rate): the figures read F_ext tick by tick
            link.request(params_message(rate_hz, home, beta_mm_s_N=beta, lambda_N=lambda_N, telemetry_divider=1))
            set_mode(link, mode)
            scenario.start = sitl.tick
            sitl.advance(int(scenario.duration * rate_hz) + 1)
            telemetry = link.telemetry_through(sitl.tick)
    rows = scenario.rows
    ticks = np.array([r[0] for r in rows])
    keep = ticks >= scenario.start
    cables = len(rows[0][5]) if rows else len(home)
    f_ext = np.full((len(rows), cables), np.nan)
    command = np.full((len(rows), cables), np.nan)
    by_tick = {t.tick - 1: t for t in telemetry}  # telemetry is sent after the tick counter advanced
    for i, tk in enumerate(ticks):
        t = by_tick.get(tk)
        if t is not None:
            f_ext[i] = np.array(t.f_ext_mN) / 1e3
        command[i] = rows[i][5]
    return {"t": (ticks[keep] - scenario.start) / rate_hz, "contact_N": np.array([r[3] for r in rows])[keep],
            "f_ext_N": f_ext[keep], "command_mm": command[keep], "tip_mm": np.array([r[4] for r in rows])[keep],
            "lambda_N": _model_lambda(blob, cables) if lambda_N is None else np.asarray(lambda_N, float)}


def _model_lambda(blob: bytes | None, cables: int = 3) -> np.ndarray:
    """The deadband of the model the firmware runs: the uploaded blob's, else the compiled-in one's."""
    return np.asarray(wb.check(blob if blob is not None else _default_blob(cables)).lambda_mN) / 1e3


def _default_blob(cables: int = 3) -> bytes:
    """The weights the native build of `cables` compiles in (platformio.ini), from the checkout."""
    from host._checkout import checkout  # the compiled-in model lives with the firmware's sources
    from host.firmware.pio import compiled_weights_dir

    checkout("runs the firmware's compiled-in model")
    return (compiled_weights_dir(cables) / "weights.bin").read_bytes()


def _touched_pushes(run: dict, scenario: BlockPushes) -> list[int]:
    """Onset tick of each push that touched the block: the first tick a cable's F_ext leaves the deadband while in
    contact (the paper's alignment), or first contact if F_ext never does. Pushes that never touch are left out."""
    rate = scenario.rate_hz
    onsets = []
    for k in range(len(scenario.depths)):
        a = int(round(k * scenario.period * rate))
        b = int(round((k * scenario.period + scenario.push_s + scenario.hold_s) * rate))
        seg = slice(a, b)
        touching = run["contact_N"][seg] > TOUCH_N
        over = np.flatnonzero(np.any(np.abs(run["f_ext_N"][seg]) > run["lambda_N"], axis=1) & touching)
        touch = np.flatnonzero(touching)
        if len(touch):
            onsets.append(a + int(over[0] if len(over) else touch[0]))
    return onsets


def answers_by_segment(run: dict, segments: list[list[int]]) -> dict:
    """Which segment's cables answered the contact of a run: per segment (its cables), the mean over the ticks in
    contact of its largest |F_ext| (N), and the largest move of any of its cables from the first command (mm)."""
    touching = run["contact_N"] > TOUCH_N
    f_ext = np.nan_to_num(np.abs(run["f_ext_N"]))
    moved = np.abs(run["command_mm"] - run["command_mm"][:1])
    return {"f_ext_in_contact_N": [float(f_ext[touching][:, g].max(axis=1).mean()) if touching.any() else 0.0
                                   for g in segments],
            "largest_move_mm": [float(moved[:, g].max()) for g in segments]}


def _impulse_figures(run: dict, scenario: BlockPushes, window_s: float = 2.0,
                     segments: list[list[int]] | None = None) -> dict:
    """Mean contact force after the onsets of the pushes that touched, and its figures (None without contact);
    with `segments` (the cables of each, for a robot of more than one), which segment's cables answered."""
    rate = scenario.rate_hz
    n = int(window_s * rate)
    t = np.arange(n) / rate
    curves = []
    for onset in _touched_pushes(run, scenario):
        c = run["contact_N"][onset:onset + n]
        curves.append(np.pad(c, (0, n - len(c))))
    figures = {"pushes": len(scenario.depths), "pushes_touched": len(curves), "touched": bool(curves)}
    if segments is not None:
        figures["answers_by_segment"] = answers_by_segment(run, segments)
    names = ("peak_N", "peak_at_s", "force_at_0.2s_N", "force_at_1s_N", "force_at_2s_N", "fraction_left_at_0.2s",
             "seconds_to_half")
    if not curves:
        return {**figures, **dict.fromkeys(names), "t_s": t.tolist(), "mean_tip_force_N": None, "curves": []}
    mean = np.mean(curves, axis=0)
    peak_i = int(np.argmax(mean))
    peak = float(mean[peak_i])

    def at(s: float) -> float:
        return float(np.interp(s, t, mean))

    half = np.flatnonzero(mean[peak_i:] <= 0.5 * peak)
    return {**figures, "peak_N": peak, "peak_at_s": float(t[peak_i]), "force_at_0.2s_N": at(0.2),
            "force_at_1s_N": at(1.0), "force_at_2s_N": at(t[-1]),
            "fraction_left_at_0.2s": at(0.2) / peak if peak > 0 else None,
            "seconds_to_half": float(t[peak_i + half[0]] - t[peak_i]) if len(half) else None,
            "t_s": t.tolist(), "mean_tip_force_N": mean.tolist(), "curves": np.array(curves).tolist()}


def impulse(rate_hz: int = 100, program=None, seed: int = 0, impulses: int = 20, blob: bytes | None = None,
            config=None, depth_range_mm=(2.0, 10.0), beta: float = BETA_MM_S_N, lambda_N=None, plant=None) -> dict:
    """One seed: `impulses` block pushes of depth_range_mm past first contact (a negative depth stops short of the
    tip), with the controller and with it off. beta, lambda_N: the controller's gain and deadband (None: the
    model's)."""
    cfg = config or load_config()
    from host.sim import SimulatedRobot

    probe = plant(seed) if plant is not None else SimulatedRobot(cfg, seed=seed, control_rate_hz=rate_hz)
    tip = probe.step(np.tile(probe.home_cables(), (int(rate_hz), 1))).tip[-1]
    # a robot of several segments is also pushed at each inner segment's end (its last disk), with a bar
    segments = probe.segments if plant is None and len(probe.segments) > 1 else None
    inner = []
    if segments is not None:
        origins, _ = probe.backbone()
        ends = [int(np.flatnonzero(probe.layout.sub_seg == s).max()) + 1 for s in range(len(segments) - 1)]
        inner = [(s, origins[e] * 1000.0) for s, e in zip(range(len(segments) - 1), ends)]
    disk_radius = cfg.si("geometry.disk_radius") * 1000.0 if plant is None else 10.0
    probe.close()
    depths = np.random.default_rng(seed).permutation(np.linspace(*depth_range_mm, impulses))  # varying intensity
    runs = {}
    for name, mode in RUNS:
        sc = BlockPushes(depths, tip, rate_hz, disk_radius_mm=disk_radius)
        runs[name] = _impulse_figures(_run(sc, rate_hz, mode, program, seed, blob=blob, config=cfg, beta=beta,
                                           lambda_N=lambda_N, plant=plant), sc, segments=segments)
    for s, disk in inner:
        for name, mode in RUNS:
            sc = BarPushes(depths, disk, rate_hz, disk_radius)
            runs[f"{name}, segment {s + 1}'s end"] = _impulse_figures(
                _run(sc, rate_hz, mode, program, seed, blob=blob, config=cfg, beta=beta, lambda_N=lambda_N), sc,
                segments=segments)
    return {"experiment": "impulse", "seed": seed, "rate_hz": rate_hz, "impulses": impulses,
            "depths_mm": [float(d) for d in depths], "runs": runs}


INSERTION_THRESHOLDS_N = (4, 5, 6, 7, 8, 10, 15)
TOUCHING_TUBE_N = 0.5  # contact force above which the robot counts as touching the tube


def through_tube_depth_mm(tube: Tube, tip_mm) -> float:
    """The stage travel that carries a tip at `tip_mm` (stage 0) through every bend of `tube` and one tube radius
    into its straight exit: the lead-in from the tip to the mouth, then the centreline's length."""
    first = tube.bend_radius * math.radians(tube.bend_angle)
    second = (tube.second_bend_radius or tube.bend_radius) * math.radians(tube.second_bend_angle)
    return float(tube.entry_z - tip_mm[2] + tube.straight_length + first + second + tube.inner_radius)


def insertion(rate_hz: int = 100, program=None, seed: int = 0, cycles: int = 10, blob: bytes | None = None,
              config=None, beta: float = BETA_MM_S_N, lambda_N=None, plant=None, depth_mm: float | None = None,
              tube: Tube | None = None) -> dict:
    """One seed: `cycles` insertions into the curved tube, with the controller and with it off. beta, lambda_N: the
    controller's gain and deadband (None: the model's). depth_mm: how far the stage pushes (None: the paper's 80 mm
    into a tube of one bend; through the whole tube, through_tube_depth_mm, into one of two, an S). Each run says
    whether the tip went through the tube's end (Tube.end) in each insertion. tube: instead of the robot's own."""
    cfg = config or load_config()
    tube = Tube.from_config(cfg) if tube is None else tube
    end_point, end_tangent = tube.end()
    if depth_mm is None and tube.second_bend_angle > 0:
        from host.sim import SimulatedRobot

        probe = plant(seed) if plant is not None else SimulatedRobot(cfg, seed=seed, control_rate_hz=rate_hz)
        try:
            tip = probe.step(np.tile(probe.home_cables(), (int(rate_hz), 1))).tip[-1]
        finally:
            probe.close()
        depth_mm = through_tube_depth_mm(tube, tip)
    depth_mm = PAPER_INSERTION_DEPTH_MM if depth_mm is None else float(depth_mm)
    runs = {}
    for name, mode in RUNS:
        sc = Insertions(rate_hz, depth_mm=depth_mm, cycles=cycles)
        sc.cycle_s = max(sc.cycle_s, 2 * sc.move_s + sc.hold_s + 1.0)  # a deeper insertion takes longer
        sc.duration = sc.cycles * sc.cycle_s
        run = _run(sc, rate_hz, mode, program, seed, obstacles=[tube], blob=blob, config=cfg, beta=beta,
                   lambda_N=lambda_N, plant=plant)
        f = run["contact_N"]
        t = run["t"]
        dt = 1.0 / rate_hz
        per = []
        for k in range(sc.cycles):
            window = (t >= k * sc.cycle_s) & (t < k * sc.cycle_s + 2 * sc.move_s + sc.hold_s)
            per.append({str(th): float((f[window] > th).sum() * dt) for th in INSERTION_THRESHOLDS_N})
        touching = f > TOUCHING_TUBE_N
        past_end = (run["tip_mm"] - end_point) @ end_tangent > 0
        through = [bool(past_end[(t >= k * sc.cycle_s) & (t < (k + 1) * sc.cycle_s)].any()) for k in range(sc.cycles)]
        runs[name] = {"touched": bool(touching.any()), "seconds_touching": float(touching.sum() * dt),
                      "insertions_through_tube": int(sum(through)), "depth_mm": depth_mm,
                      "seconds_above_N": {th: float(np.mean([p[th] for p in per])) for th in per[0]},
                      "max_contact_N": float(f.max()),
                      "mean_contact_while_touching_N": float(f[touching].mean()) if touching.any() else None,
                      "p90_contact_while_touching_N": float(np.percentile(f[touching], 90)) if touching.any() else None,
                      "t_s": t.tolist(), "contact_N": f.tolist()}
    return {"experiment": "insertion", "seed": seed, "rate_hz": rate_hz, "cycles": cycles, "runs": runs}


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




def tip_calibration(rate_hz: int = 100, program=None, seed: int = 0, poses: int = 4, directions: int = 6,
                    blob: bytes | None = None, config=None, plant=None) -> dict:
    """One seed of paper Sec. IV-C: known tip loads at several poses; fit alpha in F_tip = alpha/2 M T_ext (eq. 10).

    The controller is off (idle at each pose, reached from power-on); T_ext is the firmware's F_ext averaged over
    the last second of each load, minus its average over the unloaded second before (the model's slow bias at rest
    is not the load's). The first unloaded second of each pose is the script's own lead-in.
    """
    cfg = config or load_config()
    poses = dict(list({"straight": (0.0, 0.0, 0.0), "toward cable 1": (2.0, -1.0, -1.0),
                       "toward cable 2": (-1.0, 2.0, -1.0), "toward cable 3": (-1.0, -1.0, 2.0)}.items())[:poses])
    true_f, est_f, labels = [], [], []
    for pose_name, delta in poses.items():
        sc = CoinLoads(rate_hz, directions=directions)
        run = _run(sc, rate_hz, "idle", program, seed, blob=blob, home_offset_mm=delta, config=cfg, plant=plant)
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
    fit = {"alpha": None, "one_over_alpha": None, "r2": None, "rms_error_N": None}
    if (mag_est ** 2).sum() > 0:  # a model whose F_ext never moves gives nothing to fit
        alpha = float((mag_true * mag_est).sum() / (mag_est ** 2).sum())  # least squares through the origin
        resid = mag_true - alpha * mag_est
        fit = {"alpha": alpha, "one_over_alpha": 1 / alpha if alpha else None,
               "r2": float(1 - (resid ** 2).sum() / ((mag_true - mag_true.mean()) ** 2).sum()),
               "rms_error_N": float(np.sqrt(np.mean(resid ** 2)))}
    # direction: the external tension points away from the load (a push toward a cable slackens it)
    cos = np.sum(true_f * -est_f, axis=1) / np.maximum(mag_true * mag_est, 1e-12)
    run = {**fit, "loads": len(true_f),
           "median_direction_error_deg": float(np.degrees(np.median(np.arccos(np.clip(cos, -1, 1))))),
           "applied_N": mag_true.tolist(), "estimated_N": mag_est.tolist(), "labels": labels}
    return {"experiment": "tip-calibration", "seed": seed, "rate_hz": rate_hz, "coin_N": COIN_N,
            "poses": list(poses), "directions": directions, "paper_alpha": 1 / 3.04, "runs": {"idle": run}}


# ------------------------------------------------------------------ over seeds
EXPERIMENTS = {"impulse": impulse, "insertion": insertion, "tip-calibration": tip_calibration}
# what each experiment scripts the robot to do, beyond moving its cables: a plant must do it to stand in
NEEDS = {"impulse": "places obstacles and reports its tip", "insertion": "places obstacles and moves an insertion stage",
         "tip-calibration": "takes a force at its tip"}


class PlantUnsuitable(RuntimeError):
    """A plant cannot do what an experiment scripts (place a wall, move the stage, push the tip); one line."""


def check_plant(name: str, plant, rate_hz: int) -> None:
    """PlantUnsuitable unless a probe from `plant` (a function seed -> Plant) does what experiment `name` needs, so
    that a foreign robot is refused before the firmware starts, in one line, not in the middle of a run."""
    probe = plant(0)
    home = np.tile(probe.home_cables(), (max(1, int(rate_hz) // 10), 1))
    try:
        if name in ("impulse", "insertion"):
            probe.set_obstacles([])
        if name == "impulse":
            tip = probe.step(home).tip
            if not np.all(np.isfinite(tip)):
                raise ValueError("its tip position is not known")
        elif name == "insertion":
            probe.step(home, stage=np.full(len(home), 0.1))
        elif name == "tip-calibration":
            probe.step(home, tip_force=np.array([0.01, 0.0, 0.0]))
    except (NotImplementedError, ValueError) as exc:
        raise PlantUnsuitable(f"{name} needs a plant that {NEEDS[name]}; {type(probe).__name__} does not "
                              f"({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})") from None
    finally:
        probe.close()
COMPLIANT_EXPERIMENTS = ("impulse", "insertion")  # those that run the deadband law (beta, lambda_N); tip-calibration is idle
SERIES = ("t_s", "mean_tip_force_N", "curves", "contact_N", "applied_N", "estimated_N", "labels")  # per-tick/-load
# the headline figures of each experiment: (path in a run's figures, table label, format)
HEADLINES = {
    "impulse": [("peak_N", "mean peak tip force [N]", ".2f"), ("peak_at_s", "peak at [s]", ".3f"),
                ("fraction_left_at_0.2s", "fraction left at 0.2 s", ".3f"),
                ("seconds_to_half", "time from peak to half [s]", ".3f"),
                ("force_at_0.2s_N", "force at 0.2 s [N]", ".2f"), ("force_at_1s_N", "force at 1 s [N]", ".2f"),
                ("pushes_touched", "pushes that touched", ".1f")],
    "insertion": [("seconds_above_N/6", "time above 6 N per insertion [s]", ".2f"),
                  ("seconds_above_N/7", "time above 7 N per insertion [s]", ".2f"),
                  ("seconds_above_N/8", "time above 8 N per insertion [s]", ".2f"),
                  ("max_contact_N", "max contact force [N]", ".1f"),
                  ("p90_contact_while_touching_N", "90th percentile in contact [N]", ".1f"),
                  ("seconds_touching", "time touching the tube [s]", ".1f")],
    "tip-calibration": [("one_over_alpha", "1/alpha", ".2f"), ("r2", "R^2 of the fit", ".3f"),
                        ("rms_error_N", "fit error, rms [N]", ".3f"),
                        ("median_direction_error_deg", "median direction error [deg]", ".1f")],
}


def spread(values) -> dict:
    """Mean, sample standard deviation, min and max of the values that exist (None: a seed without the figure)."""
    present = [float(v) for v in values if v is not None]
    stats = {"n": len(present), "values": [None if v is None else float(v) for v in values]}
    if not present:
        return {**stats, "mean": None, "std": None, "min": None, "max": None}
    return {**stats, "mean": float(np.mean(present)), "std": float(np.std(present, ddof=1)) if len(present) > 1 else 0.0,
            "min": min(present), "max": max(present)}


def _figures_over_seeds(runs: list[dict]) -> dict:
    """spread() of every numeric figure (nested dicts too) of one run label over seeds; series are left out."""
    out = {}
    for key, value in runs[0].items():
        if key in SERIES or isinstance(value, (list, str)):
            continue
        if isinstance(value, dict):
            out[key] = _figures_over_seeds([r[key] for r in runs])
        elif isinstance(value, bool):
            out[key] = sum(bool(r[key]) for r in runs)  # how many seeds
        else:
            out[key] = spread([r[key] for r in runs])
    return out


def _without_series(d):
    if isinstance(d, dict):
        return {k: _without_series(v) for k, v in d.items() if k not in SERIES}
    return d


def figure(stats: dict, path: str):
    """The entry at a path ("seconds_above_N/6") of a figures dict."""
    for part in path.split("/"):
        stats = stats[part]
    return stats


def run(name: str, out: Path | None, seeds=range(5), rate_hz: int = 100, program=None, blob: bytes | None = None,
        robot_config: str | None = None, weights: str | None = None, progress=None, plant=None,
        plant_name: str | None = None, **options) -> dict:
    """Experiment `name` for every seed; per seed and over seeds, every run (compliant, controller off, or idle)
    with the mean and spread of each figure. Writes out.json and out.png when out is given.

    plant: a function seed -> Plant (an AnalogGauges running at rate_hz) instead of the built-in simulator of
    robot_config; checked first (check_plant). plant_name: what to call it in the results.
    options go to the experiment (impulses, cycles, poses, directions, depth_range_mm; beta and lambda_N for the
    compliant ones)."""
    if plant is not None:
        if robot_config is not None:
            raise PlantUnsuitable("give a plant or a robot configuration, not both")
        check_plant(name, plant, rate_hz)
        options["plant"] = plant
    cfg = load_config(robot_config)
    if plant is None:  # a rate the simulator cannot tick is refused before the firmware is built
        cfg.with_overrides({"sensor.control_rate": (float(rate_hz), "Hz")})
    if program is None:  # the native build of the robot's cable count
        from host.firmware.pio import build, env_for

        cables = cfg.tendon_count if plant is None else cables_of(lambda: plant(0))
        try:
            env = env_for("native", cables)
        except ValueError as exc:
            raise PlantUnsuitable(str(exc)) from None
        program = build(env)
    per_seed = []
    for seed in seeds:
        per_seed.append(EXPERIMENTS[name](rate_hz=rate_hz, program=program, seed=seed, blob=blob, config=cfg,
                                          **options))
        if progress:
            progress(per_seed[-1])
    labels = list(per_seed[0]["runs"])
    result = {"experiment": name, "rate_hz": rate_hz, "seeds": [m["seed"] for m in per_seed],
              # a plant is the robot: no robot configuration of the built-in simulator stands beside it
              "robot_config": None if plant is not None else robot_config or "default", "weights": weights or "compiled-in",
              "plant": plant_name or ("another plant" if plant is not None else "built-in simulator"),
              "options": {k: (list(v) if isinstance(v, tuple) else asdict(v) if k == "tube" else v)
                          for k, v in options.items() if k != "plant"},
              "paper": PAPER.get(name, {"alpha": 1 / 3.04}),
              "figures": {label: _figures_over_seeds([m["runs"][label] for m in per_seed]) for label in labels},
              "never_touched": {label: [m["seed"] for m in per_seed if m["runs"][label].get("touched") is False]
                                for label in labels}}
    if name == "impulse":  # the mean response over seeds (seeds without contact left out)
        result["mean_over_seeds"] = {}
        for label in labels:
            curves = [m["runs"][label]["mean_tip_force_N"] for m in per_seed if m["runs"][label]["touched"]]
            result["mean_over_seeds"][label] = {"t_s": per_seed[0]["runs"][label]["t_s"],
                                                "mean_tip_force_N": np.mean(curves, 0).tolist() if curves else None}
    result["per_seed"] = [_without_series(m) for m in per_seed]
    if out is not None:
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        PLOTS[name](per_seed, result, out)
        out.with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
    return result


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _seeds_text(result: dict) -> str:
    s = result["seeds"]
    return f"seed {s[0]}" if len(s) == 1 else f"{len(s)} seeds"


def _plot_impulse(per_seed: list[dict], result: dict, out: Path) -> None:
    """Each seed's mean response thin, the mean over seeds thick."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    for name, color in (("compliant", "tab:blue"), ("controller off", "tab:gray")):
        t = np.asarray(per_seed[0]["runs"][name]["t_s"])
        for m in per_seed:
            r = m["runs"][name]
            if r["touched"]:
                ax.plot(t, r["mean_tip_force_N"], color=color, lw=0.6, alpha=0.4)
        mean = result["mean_over_seeds"][name]["mean_tip_force_N"]
        if mean is not None:
            ax.plot(t, mean, color=color, lw=2, label=f"{name}: mean over {_seeds_text(result)} "
                                                      f"(thin: each seed's mean of its pushes)")
    ax.axvline(0.2, color="k", ls=":", lw=1)
    ax.text(0.21, ax.get_ylim()[1] * 0.92, "0.2 s", fontsize=8)
    ax.set_xlabel("time after onset [s]")
    ax.set_ylabel("tip force on the block [N]")
    ax.set_title(f"Impulse response through the firmware from power-on (SITL, {result['rate_hz']} Hz control), "
                 f"cf. paper Fig. 9", fontsize=9)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    fig.savefig(out.with_suffix(".png"), dpi=110)
    plt.close(fig)


def _plot_insertion(per_seed: list[dict], result: dict, out: Path) -> None:
    """The first seed's contact force over time; every seed's time above each threshold."""
    plt = _pyplot()
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(8, 6), constrained_layout=True)
    for name, color in (("compliant", "tab:blue"), ("controller off", "tab:gray")):
        first = per_seed[0]["runs"][name]
        ax.plot(first["t_s"], first["contact_N"], color=color, lw=0.7, label=f"{name} (seed {per_seed[0]['seed']})")
        th = sorted(first["seconds_above_N"], key=float)
        x = [float(v) for v in th]
        for m in per_seed:
            bx.plot(x, [m["runs"][name]["seconds_above_N"][v] for v in th], "-", color=color, lw=0.6, alpha=0.4)
        mean = [result["figures"][name]["seconds_above_N"][v]["mean"] for v in th]
        bx.plot(x, mean, "o-", color=color, label=f"{name}: mean over {_seeds_text(result)}")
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
    ax.set_title(f"{per_seed[0]['cycles']} insertions into the curved tube through the firmware from power-on "
                 f"(SITL), cf. paper Fig. 11-12", fontsize=9)
    fig.savefig(out.with_suffix(".png"), dpi=110)
    plt.close(fig)


def _plot_calibration(per_seed: list[dict], result: dict, out: Path) -> None:
    """Every seed's loads, applied against estimated with that seed's alpha, coloured by pose."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4.5), constrained_layout=True)
    colors = {}
    top = 0.0
    for m in per_seed:
        r = m["runs"]["idle"]
        if r["alpha"] is None:
            continue
        true_n, est_n, labels = np.array(r["applied_N"]), r["alpha"] * np.array(r["estimated_N"]), np.array(r["labels"])
        top = max(top, true_n.max(), est_n.max())
        for pose in dict.fromkeys(labels):
            sel = labels == pose
            line, = ax.plot(true_n[sel], est_n[sel], "o", ms=3, alpha=0.5, color=colors.get(pose),
                            label=None if pose in colors else pose)
            colors.setdefault(pose, line.get_color())
    ax.plot([0, top * 1.1], [0, top * 1.1], "k--", lw=1)
    ax.set_xlabel("applied tip force [N] (9 g coins)")
    ax.set_ylabel("tip force from external tensions, alpha/2 |M T| [N]")
    a = result["figures"]["idle"]["one_over_alpha"]
    text = "no fit" if a["mean"] is None else f"alpha = 1/{a['mean']:.2f} (sd {a['std']:.2f})"
    ax.set_title(f"{text} over {_seeds_text(result)} (paper 1/3.04)", fontsize=9)
    if colors:
        ax.legend(fontsize=8)
    fig.savefig(out.with_suffix(".png"), dpi=110)
    plt.close(fig)


PLOTS = {"impulse": _plot_impulse, "insertion": _plot_insertion, "tip-calibration": _plot_calibration}


# ------------------------------------------------------------------ reporting
def _stat_text(stats, fmt: str) -> str:
    if isinstance(stats, int):  # a count of seeds
        return str(stats)
    if stats["mean"] is None:
        return "-"
    if stats["n"] == 1:
        return format(stats["mean"], fmt)
    return (f"{format(stats['mean'], fmt)} ± {format(stats['std'], fmt)} "
            f"[{format(stats['min'], fmt)}, {format(stats['max'], fmt)}]")


def table(result: dict) -> str:
    """The headline figures, mean ± standard deviation [min, max] over seeds, one column per run."""
    labels = list(result["figures"])
    seeds = result["seeds"]
    head = (f"{result['experiment']} @ {result['rate_hz']} Hz, {len(seeds)} seed{'s' if len(seeds) > 1 else ''} "
            f"({', '.join(map(str, seeds))}), robot {result['robot_config'] or result['plant']}, weights {result['weights']}")
    width = max(len(label) for _, label, _ in HEADLINES[result["experiment"]])
    lines = [head, f"  {'':<{width}}  " + "".join(f"{label:<34}" for label in labels)]
    for path, label, fmt in HEADLINES[result["experiment"]]:
        cells = [_stat_text(figure(result["figures"][run_label], path), fmt) for run_label in labels]
        lines.append(f"  {label:<{width}}  " + "".join(f"{c:<34}" for c in cells))
    for run_label, seeds_without in result["never_touched"].items():
        if seeds_without:
            what = "the block" if result["experiment"] == "impulse" else "the tube"
            lines.append(f"  {run_label}: never touched {what} with seed{'s' if len(seeds_without) > 1 else ''} "
                         f"{', '.join(map(str, seeds_without))}: no figures from {'them' if len(seeds_without) > 1 else 'it'}")
    return "\n".join(lines)


def _mean(result: dict, run_label: str, path: str):
    return figure(result["figures"][run_label], path)["mean"]


def summary_line(result: dict) -> str:
    """One line per experiment: the means over seeds, ours beside the paper's."""
    name, rate, n = result["experiment"], result["rate_hz"], len(result["seeds"])
    over = f"mean over {n} seeds" if n > 1 else f"seed {result['seeds'][0]}"
    if name in ("impulse", "insertion"):
        what = "the block" if name == "impulse" else "the tube"
        if len(result["never_touched"]["compliant"]) == n:
            return f"{name} @ {rate} Hz: the robot never touched {what} ({over}): nothing to measure"
    if name == "impulse":
        left = _mean(result, "compliant", "fraction_left_at_0.2s")
        off = _mean(result, "controller off", "fraction_left_at_0.2s")
        pct = lambda v: "-" if v is None else f"{100 * v:.0f} %"  # noqa: E731
        return (f"impulse @ {rate} Hz ({over}): peak {_mean(result, 'compliant', 'peak_N'):.2f} N, {pct(left)} left at "
                f"0.2 s (controller off: {pct(off)}); paper: reduced within 0.2 s")
    if name == "insertion":
        a = [_mean(result, "compliant", f"seconds_above_N/{th}") for th in (6, 7, 8)]
        off = [_mean(result, "controller off", f"seconds_above_N/{th}") for th in (6, 7, 8)]
        off_text = "/".join("-" if v is None else f"{v:.2f}" for v in off)
        return (f"insertion @ {rate} Hz ({over}): time above 6/7/8 N {a[0]:.2f}/{a[1]:.2f}/{a[2]:.2f} s, max "
                f"{_mean(result, 'compliant', 'max_contact_N'):.1f} N (controller off: {off_text} s, max "
                f"{_mean(result, 'controller off', 'max_contact_N'):.1f} N); paper: 0.54/0.23/0.07 s, 5-7 N")
    inv = _mean(result, "idle", "one_over_alpha")
    if inv is None:
        return f"tip calibration @ {rate} Hz ({over}): F_ext did not respond to the loads: no alpha; paper: 1/3.04"
    return (f"tip calibration @ {rate} Hz ({over}): alpha = 1/{inv:.2f} (R^2 {_mean(result, 'idle', 'r2'):.2f}, "
            f"direction error {_mean(result, 'idle', 'median_direction_error_deg'):.0f} deg); paper: 1/3.04")
