"""`host collect` and `host data`: recording training data and inspecting recordings."""

from __future__ import annotations

from pathlib import Path

from host.cli.common import UserError, _band, _output_dir, _positive, _robot_config, baud_arg, motion_args, plant_arg, plant_factory_for, robot_config_arg


def cmd_collect(args) -> int:
    from host.data.collect import CollectionError, collect
    from host.data.recording import RecordingError
    from host.data.surface import BandError

    seconds = args.hours * 3600.0 if args.hours is not None else args.minutes * 60.0
    if getattr(args, "plant", None) is None:  # the simulator or a board of --robot-config: its safe force is known
        try:  # now, before a progress bar is drawn or a directory made
            args.band.validate(float(_robot_config(args).si("servo.max_safe_force")))
        except BandError as exc:
            raise UserError(f"--band: {exc}") from None
    factory = plant_factory_for(args)
    try:
        # a collection refused before its first row leaves no empty directory behind
        with _output_dir(Path(args.out), create=False):
            result = collect(Path(args.out), factory, seconds, args.band, seed=args.seed, resume=args.resume,
                             overwrite=args.overwrite, progress=not args.quiet, part_seconds=args.part_seconds,
                             recipe=args.recipe)
    except (RecordingError, BandError) as exc:
        raise UserError(str(exc)) from None
    except CollectionError as exc:
        raise UserError(f"collection stopped: {exc}") from None
    except RuntimeError as exc:  # LinkError, SitlError: the firmware or its port failed
        raise UserError(f"collection stopped: {exc}") from None
    st = result.stats
    inside = 100.0 * (1 - st.outside_ticks / max(1, st.ticks))
    print(f"recorded {result.seconds:.1f} s ({result.rows} rows) into {result.root} in {result.wall_seconds:.1f} s; "
          f"{inside:.2f} % of new ticks inside the band, {st.events} band events")
    return 0


def cmd_data_info(args) -> int:
    import json

    from host.data.summary import format_summary, summarize
    from host.data.recording import RecordingError

    try:
        summary = summarize(args.recording)
    except RecordingError as exc:
        raise UserError(str(exc)) from None
    print(json.dumps(summary, indent=1) if args.json else format_summary(summary))
    return 0


def register(sub) -> None:
    """Adds this group's commands to `host`'s subcommands."""
    col = sub.add_parser("collect", help="record training data (paper Sec. V-C) from the simulator or a robot")
    col.add_argument("--out", required=True, help="recording directory")
    length = col.add_mutually_exclusive_group(required=True)
    length.add_argument("--hours", type=_positive(float), help="total robot time to record")
    length.add_argument("--minutes", type=_positive(float), help="total robot time to record")
    col.add_argument("--band", type=_band, default="5,40", help="tension band LOW,HIGH in N (default 5,40)")
    col.add_argument("--seed", type=int, default=0, help="seed of the motion and of the simulated robot (a resume "
                     "keeps the recording's own)")
    col.add_argument("--recipe", choices=("coverage", "paper"), default="coverage",
                     help="coverage (default): the paper's motion plus moves off its surface, rests and power cycles; "
                          "paper: the paper's Sec. V-C surface only (a resume keeps the recording's own)")
    col.add_argument("--resume", action="store_true", help="continue an existing recording")
    col.add_argument("--overwrite", action="store_true", help="replace an existing recording")
    col.add_argument("--port", help="the firmware's serial port (a board, a SITL pty, socket://...), or 'sitl' to run "
                     "the native firmware against the simulator; default: the simulator directly")
    baud_arg(col)
    motion_args(col)
    col.add_argument("--part-seconds", type=_positive(float), default=600.0, help="robot seconds per Parquet part")
    col.add_argument("--quiet", action="store_true", help="no progress bar")
    robot_config_arg(col)
    plant_arg(col)
    col.set_defaults(func=cmd_collect)
    data = sub.add_parser("data", help="inspect recordings").add_subparsers(dest="data_command", required=True)
    info = data.add_parser("info", help="summarise a recording: duration, ranges, band violations, parts, damage")
    info.add_argument("recording", help="recording directory")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")
    info.set_defaults(func=cmd_data_info)
