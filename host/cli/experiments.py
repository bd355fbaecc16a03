"""`host experiment`: the paper's experiments through the firmware in SITL."""

from __future__ import annotations

from pathlib import Path

from host.cli.common import (REST_MINUTES, SEED, UserError, for_cables, _deadband, _each, _make_plant, _named_plant, _output_dir,
                             _positive, _read_blob, _robot_config, _weights_meet_robot, other_robot_arg, plant_arg,
                             robot_config_arg)


def cmd_experiment(args) -> int:
    from host.experiments import paper as E

    if args.rest_minutes is None:  # all ends with a short rest check; a single experiment only when asked
        args.rest_minutes = 2.0 if args.name == "all" else 0.0
    out = Path(args.out)
    named = _named_plant(args, "--robot-config")
    robot = _robot_config(args)  # a bad robot config is one line before anything runs
    if named is None:  # a deadband per cable of this robot, checked before anything is built
        for_cables(args.deadband, robot.tendon_count, "--lambda")
    blob = _read_blob(args.weights) if args.weights else None
    _weights_meet_robot(blob, args.robot_config, named, args.rate[0], args.other_robot)
    names = list(E.EXPERIMENTS) if args.name == "all" else [args.name]
    tube = None
    if args.tube:
        from host.plant import Tube
        from host.sim.config import ConfigError, load_tube_config

        if "insertion" not in names:
            raise UserError("--tube is for the insertion experiment")
        try:
            tube = Tube.from_config(load_tube_config(args.tube))
        except ConfigError as exc:
            raise UserError(str(exc)) from None
    seeds = range(args.seed, args.seed + args.seeds)
    results = []
    if named is not None:
        print(f"the simulated board's gauges are calibrated from {args.plant}'s own calibration (describe()) before "
              "each run, as a calibration bench would", flush=True)
    with _output_dir(out):  # one refused at its start (a rate the robot cannot run) leaves no empty directory
        for name in names:
            for rate in args.rate:
                path = out / f"{name}-{rate}hz"
                controller = {}  # the deadband law's settings, for the experiments that run it
                if name in E.COMPLIANT_EXPERIMENTS:
                    controller = {k: v for k, v in (("beta", args.beta), ("lambda_N", _each(args.deadband)))
                                  if v is not None}
                if name == "insertion" and tube is not None:
                    controller["tube"] = tube
                if named is not None:  # a foreign robot at this rate; E.run checks it can do what `name` scripts
                    controller["plant"] = lambda seed, rate=rate: _make_plant(named, seed, rate)
                    controller["plant_name"] = args.plant
                try:
                    r = E.run(name, path, seeds, rate_hz=rate, blob=blob, robot_config=args.robot_config,
                              weights=args.weights, **controller)
                except RuntimeError as exc:
                    raise UserError(str(exc).splitlines()[0]) from None
                results.append(r)
                print(E.table(r))
                print(f"wrote {path}.png and {path}.json\n", flush=True)
    rest = None
    if args.rest_minutes > 0:  # the same firmware, model and settings left alone
        rest = _rest_check(args, blob, named)
    print("summary (ours; the paper's after the semicolon):")
    for r in results:
        print("  " + E.summary_line(r))
    if rest is not None:
        print("  " + rest)
    return 0


def _rest_check(args, blob, named) -> str:
    """A short rest bench with the experiments' settings: compliant from power-on, nothing touching; its line."""
    from host.experiments.rest import THRESHOLD_MM, RestCase, RestError, run_case
    from host.protocol.commands import BETA_MM_S_N

    seeds = range(args.seed, args.seed + min(args.seeds, 2))
    case = RestCase("rest", args.robot_config, blob, args.weights, plant=args.plant if named is not None else None)
    lam = _each(args.deadband)
    try:
        c = run_case(case, seeds, args.rest_minutes, args.rate[0], lambda_N=lam,
                     beta=BETA_MM_S_N if args.beta is None else args.beta)
    except RestError as exc:
        raise UserError(str(exc)) from None
    worst = c["worst_max_excursion_mm"]
    limit = f", a travel limit reached in {len(c['seeds_at_travel_limit'])}" if c["seeds_at_travel_limit"] else ""
    n = len(seeds)
    return (f"rest @ {args.rate[0]} Hz ({n} seed{'s' if n > 1 else ''}, {args.rest_minutes:g} min compliant from "
            f"power-on, nothing touching): worst cable excursion {worst:.3f} mm{limit} "
            f"({'within' if c['passed'] else 'OVER'} {THRESHOLD_MM} mm); controller off: 0 mm by definition; "
            f"the full bench is host bench rest (10 min, every robot)")


def register(sub) -> None:
    """Adds this group's commands to `host`'s subcommands."""
    exp = sub.add_parser("experiment", help="the paper's experiments through the firmware in SITL (PNG + JSON)")
    exp.add_argument("name", choices=("impulse", "insertion", "tip-calibration", "all"), help="the experiment, "
                     "or all three")
    exp.add_argument("--weights", help="weights.bin (or a .pt model) to upload into the firmware first (default: its "
                     "compiled-in model)")
    exp.add_argument("--out", default="out/experiments", help="directory for NAME-RATEhz.png/.json")
    exp.add_argument("--rate", type=_positive(int), nargs="+", default=[100],
                     help="control rate(s) in Hz, e.g. 100 1000")
    exp.add_argument("--seed", type=SEED, default=0, help="first seed")
    exp.add_argument("--seeds", type=_positive(int), default=5, help="seeds to run, from --seed on (default 5): "
                     "mean, standard deviation, min and max of every figure")
    exp.add_argument("--beta", type=_positive(float), help="the deadband law's gain in mm/s per N past lambda, for "
                     "impulse and insertion (default 5)")
    exp.add_argument("--lambda", dest="deadband", type=_deadband, metavar="A,B,C", help="deadband in N per cable "
                     "instead of the model's, for impulse and insertion")
    exp.add_argument("--tube", metavar="FILE", help="insertion: a TOML of [tube] entries (or a bundled tube: "
                     "two-segment-s-tube) instead of the robot's own tube; one of two bends is pushed all the way "
                     "through")
    exp.add_argument("--rest-minutes", type=REST_MINUTES, default=None, metavar="M",
                     help="then leave the robot compliant from power-on for M minutes (2 seeds), nothing touching, "
                          "and report how far it walked; 0: skip (default: 2 with all, else 0)")
    robot_config_arg(exp)
    plant_arg(exp, "the robot behind the firmware; it must give its gauges' analogue level (host.plant.AnalogGauges) "
              "and do what the experiment scripts (a wall, the insertion stage, a tip load)")
    other_robot_arg(exp)
    exp.set_defaults(func=cmd_experiment)
