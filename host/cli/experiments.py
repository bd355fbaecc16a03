"""`host experiment`: the paper's experiments through the firmware in SITL."""

from __future__ import annotations

from pathlib import Path

from host.cli.common import (UserError, _deadband, _make_plant, _named_plant, _output_dir, _positive, _read_blob,
                             _robot_config, plant_arg, robot_config_arg)


def cmd_experiment(args) -> int:
    from host.experiments import paper as E

    out = Path(args.out)
    named = _named_plant(args, "--robot-config")
    _robot_config(args)  # a bad robot config is one line before anything runs
    blob = _read_blob(args.weights) if args.weights else None
    names = list(E.EXPERIMENTS) if args.name == "all" else [args.name]
    seeds = range(args.seed, args.seed + args.seeds)
    results = []
    with _output_dir(out):  # one refused at its start (a rate the robot cannot run) leaves no empty directory
        for name in names:
            for rate in args.rate:
                path = out / f"{name}-{rate}hz"
                controller = {}  # the deadband law's settings, for the experiments that run it
                if name in E.COMPLIANT_EXPERIMENTS:
                    controller = {k: v for k, v in (("beta", args.beta), ("lambda_N", args.deadband)) if v is not None}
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
    print("summary (ours; the paper's after the semicolon):")
    for r in results:
        print("  " + E.summary_line(r))
    return 0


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
    exp.add_argument("--seed", type=int, default=0, help="first seed")
    exp.add_argument("--seeds", type=_positive(int), default=5, help="seeds to run, from --seed on (default 5): "
                     "mean, standard deviation, min and max of every figure")
    exp.add_argument("--beta", type=_positive(float), help="the deadband law's gain in mm/s per N past lambda, for "
                     "impulse and insertion (default 5)")
    exp.add_argument("--lambda", dest="deadband", type=_deadband, metavar="A,B,C", help="deadband in N per cable "
                     "instead of the model's, for impulse and insertion")
    robot_config_arg(exp)
    plant_arg(exp, "the robot behind the firmware; it must give its gauges' analogue level (host.plant.AnalogGauges) "
              "and do what the experiment scripts (a wall, the insertion stage, a tip load)")
    exp.set_defaults(func=cmd_experiment)
