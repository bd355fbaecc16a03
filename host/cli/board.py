"""`host upload-weights`, `run`, `monitor`, `doctor`, `tare` and `calibrate`: a board over the serial link."""

from __future__ import annotations

import sys
from pathlib import Path

from host.cli.common import (UserError, for_cables, _at_least, _baud, _check_port, _connected, _deadband, _motion, _motion_given,
                             _new_file, _positive, _read_blob, _robot_config, _tcp_port, _warn, _writable_file, baud_arg,
                             gauge_port_args, motion_args, open_view)


def cmd_upload_weights(args) -> int:
    from host.protocol.commands import upload_weights

    _check_port(args.port)  # both checked before SITL starts or a board is touched
    blob = _read_blob(args.weights, warn=_warn)
    with _connected(args.port, _baud(args)) as (link, _):
        info = upload_weights(link, blob)
    print(f"uploaded LSTM-{info.hidden} ({info.size} bytes, model {info.model_id.hex()}) and activated it")
    return 0


def cmd_run(args) -> int:
    from host.protocol import messages as pm
    from host.protocol.commands import (BETA_MM_S_N, board_home, check_motion, params_message, region_warning, request,
                               set_mode, wait_at_home)

    home, travel, speed = _motion(args)
    # the stored home is where the servos start at power-on (the pose the robot is parked at): a board's own,
    # never the simulator's guess; SITL ('sitl') knows its simulated robot's
    if args.save and args.port != "sitl" and home is None:
        raise UserError("--save on a board needs --home A,B,C: the take-up in mm each cable is parked at, where the "
                        "servos start at the next power-on")
    with _connected(args.port, _baud(args)) as (link, sitl):
        rate = link.hello.control_rate_hz
        off = link.hello.servo == pm.Servo.OFF
        home = for_cables(home, link.cables, "--home")
        if home is None and sitl:
            home = sitl.robot.home_cables()
        send = args.beta is not None or args.save or args.boot or _motion_given(args) or (off and sitl is not None)
        if off and args.mode != "idle" and home is None:
            raise UserError(f"the board has no home pose stored, so its servos are off: give --home A,B,C (the "
                            f"take-up in mm each cable is parked at) to run it in {args.mode} mode")
        if send:
            if home is None:  # other settings only: keep the home the board holds
                home = board_home(link)
                if home is None:
                    raise UserError("the board shows no home pose (it is not idle at home): give --home A,B,C in mm")
            try:
                check_motion(home, travel, speed)
            except ValueError as exc:
                raise UserError(str(exc)) from None
            if args.mode == "idle":  # idle first: a save writes flash, which the board refuses outside idle
                set_mode(link, "idle")
            request(link, params_message(rate, home, beta_mm_s_N=args.beta if args.beta is not None else BETA_MM_S_N,
                                         q_range_mm=travel, max_speed_mm_s=speed,
                                         boot_mode=args.mode if args.boot else "idle", save=args.save),
                    "saving the parameters" if args.save else "setting the parameters")
            wait_at_home(link, home, speed)  # idle ramps to a new home slowly; the mode starts from there
        # before the controller runs: a setpoint outside the model's training region is held by the firmware's guard
        outside = region_warning(link, home, compliant=args.mode == "compliant") if home is not None or \
            args.mode == "compliant" else None
        if outside:
            _warn(outside)
        set_mode(link, args.mode)
        if args.seconds:
            tel = link.wait_telemetry(max(1, int(args.seconds * rate)), timeout=args.seconds * 10 + 10)[-1]
            print(f"{pm.Mode(tel.mode).name.lower()} mode after {args.seconds:g} s; "
                  f"F_ext {[round(v / 1000, 3) for v in tel.f_ext_mN]} N")
        if not send and off:
            print("note: the board has no home pose stored: its servos stay off (no pulses) until one is set with "
                  "--home", file=sys.stderr)
    print(f"firmware on {args.port} is in {args.mode} mode")
    return 0


def _record_target(args):
    """monitor --record's file and format ('mcap' or 'csv'), checked before anything connects; (None, None) without."""
    if not args.record:
        if args.overwrite and not args.rrd:
            raise UserError("--overwrite replaces --record's (or --rrd's) file: give --record OUT.mcap or OUT.csv")
        return None, None
    path = Path(args.record)
    kind = path.suffix.lower().lstrip(".")
    if kind not in ("mcap", "csv"):
        raise UserError(f"--record writes a .mcap or a .csv file, not '{path.name}'")
    if kind == "mcap":
        from host.interop import mcap_log  # noqa: F401  (the mcap extra, said in one line before connecting)
    return _writable_file(_new_file(path, "--record", args.overwrite)), kind


def _telemetry_recorder(path, kind, link, args, shapes):
    """What monitor --record writes with: every telemetry frame, as it arrives (poll() it, close() it)."""
    from host.interop.csv_export import ExportError

    try:
        if kind == "csv":
            from host.interop.csv_export import TelemetryCsv

            return TelemetryCsv(path, link, overwrite=args.overwrite)
        from host.interop.mcap_log import TelemetryRecorder

        return TelemetryRecorder(path, link, overwrite=args.overwrite, shapes=shapes, port=args.port)
    except ExportError as exc:
        raise UserError(str(exc)) from None


def _live_view(args):
    """monitor --view's rerun View, made before anything connects (a missing 'view' extra is said first); None
    without --view."""
    if not args.view:
        given = [flag for flag, value in (("--rrd", args.rrd), ("--web-port", args.web_port), ("--open", args.open),
                                          ("--lambda", args.deadband)) if value]
        if given:
            raise UserError(f"{', '.join(given)} {'goes' if len(given) == 1 else 'go'} with --view")
        return None
    from host.interop.rerun_view import import_rerun

    import_rerun("host monitor --view")  # the 'view' extra, said in one line first
    _check_port(args.port)  # a port that is not there is refused before a viewer starts or a file is made
    if args.rrd:
        rrd = _new_file(Path(args.rrd), "--rrd", args.overwrite)
        if args.record and rrd.absolute() == Path(args.record).absolute():
            raise UserError("--rrd and --record name the same file")
        _writable_file(rrd)
    view = open_view(f"host monitor {args.port}", shape=args.port == "sitl", live=True, save=args.rrd,
                     web_port=args.web_port, open_browser=args.open, subject="host monitor --view")
    print(f"live view: {view.url} (rerun's web viewer, served while this command runs"
          + (f"; also saved to {args.rrd})" if args.rrd else ")"), flush=True)
    return view


def cmd_monitor(args) -> int:
    import time

    from host.protocol import messages as pm
    from host.protocol.commands import board_region, fault_names
    from host.protocol.link import version_text

    def row(values, scale, fmt):
        return " ".join(format(v / scale, fmt) for v in values)

    _check_port(args.port)  # a port that is not there is refused before --record's folders are made
    record, kind = _record_target(args)
    shapes = None
    if kind == "mcap" and args.port == "sitl":  # SITL knows its robot's shape: the file gets the robot in 3-D too
        from host.interop.mcap_log import ShapeProbe

        shapes = ShapeProbe(1)
    recorder = None
    view, streamer = _live_view(args), None
    with _connected(args.port, _baud(args), scenario=shapes) as (link, sitl):
        if shapes is not None:
            from host.interop.mcap_log import scene_step

            shapes.step, shapes.robot = scene_step(link.hello.control_rate_hz), sitl.robot
        if record is not None:
            recorder = _telemetry_recorder(record, kind, link, args, shapes)
        hello = link.hello
        print(f"firmware {version_text(hello.firmware_version)}, LSTM-{hello.hidden}, {hello.control_rate_hz} Hz, "
              f"model {bytes(hello.model_id).hex()[:12]}, "
              + ("training region bounded" if board_region(hello) else "no training region (unbounded)"))
        if hello.servo == pm.Servo.OFF:
            print("servos off: no home pose stored, so no pulses until one is set (host run idle --home A,B,C --save)")
        print(f"{'tick':>9} {'mode':>9} {'faults':>6} | {'tension [N]':^20} | {'F_int [N]':^20} | {'F_ext [N]':^20} | "
              f"{'command [mm]':^23} | flags (region: a move out of the training region held)")
        if view is not None:  # every frame to the view, from a thread; the lines below go on as they are
            from host.interop.rerun_view import Streamer

            streamer = Streamer(link, view, plant=sitl.robot if sitl else None, deadband_N=args.deadband)
        started = time.monotonic()
        try:
            while args.seconds is None or time.monotonic() - started < args.seconds:
                t = link.wait_telemetry(1, timeout=5)[-1]
                line = (f"{t.tick:>9} {pm.Mode(t.mode).name.lower():>9} {t.faults:>6x} | "
                        f"{row(t.tension_mN, 1e3, '6.2f')} | {row(t.f_int_mN, 1e3, '6.2f')} | "
                        f"{row(t.f_ext_mN, 1e3, '6.2f')} | {row(t.command_nm, 1e6, '7.3f')} | {fault_names(t.faults)}")
                print(line, end="\r" if sys.stdout.isatty() else "\n", flush=True)
                if recorder is not None:
                    try:
                        recorder.poll()
                    except OSError as exc:  # a full or vanished disk: what was flushed stays readable
                        raise UserError(f"recording to '{record}' stopped: {exc.strerror or exc}") from None
                time.sleep(args.interval)
        except KeyboardInterrupt:
            pass
        finally:
            unclosed = None
            if recorder is not None:
                try:
                    recorder.close()
                except OSError as exc:  # said below, unless another error is already on its way out
                    unclosed = exc
            if streamer is not None:
                streamer.stop()
                view.close()
        if unclosed is not None:
            raise UserError(f"closing '{record}' failed: {unclosed.strerror or unclosed}; its flushed chunks stay "
                            "readable (host data recover)")
    print()
    if recorder is not None:
        print(f"recorded {recorder.frames} telemetry frames to {record}")
    return 0


def cmd_doctor(args) -> int:
    import json

    from host.protocol import messages as pm
    from host.protocol.commands import params_message, wait_at_home
    from host.board.doctor import DoctorError, DoctorSettings, print_report, timed_run
    from host.protocol.link import LinkError

    if args.excursion > 2.0:
        raise UserError(f"--excursion must be at most 2 mm (a small, safe move), not {args.excursion:g}")
    _check_port(args.port)  # before --json's folders are made
    if args.json:
        _writable_file(Path(args.json))
    settings = DoctorSettings(excursion_mm=args.excursion, noise_limit_N=args.noise_limit)
    with _connected(args.port, _baud(args)) as (link, sitl):
        try:
            if sitl is not None and link.hello.servo == pm.Servo.OFF:
                # a SITL started for this command knows its robot's home, as an owner knows theirs (host run idle
                # --home): parked there first, like a board that has one stored
                home = sitl.robot.home_cables()
                link.request(params_message(link.hello.control_rate_hz, home))
                wait_at_home(link, home, 20.0)
            report = timed_run(link, settings, clear_fault=args.clear_fault, port=args.port)
        except (DoctorError, LinkError) as exc:
            raise UserError(f"doctor stopped: {exc}") from None
    print_report(report, args.port)
    if args.json:
        Path(args.json).write_text(json.dumps({"port": args.port, **report.as_dict()}, indent=1) + "\n")
        print(f"wrote {args.json}")
    return 1 if report.problems else 0


def _gauge_bench(args):
    """(config, scenario) of --port sitl for tare and calibration: --robot-config's robot on a simulated bench whose
    cables the command unhooks and loads itself (host.firmware.sitl.GaugeRig); (None, None) for a board."""
    if args.port != "sitl":
        return None, None
    from host.firmware.sitl import GaugeRig

    return _robot_config(args), GaugeRig()


def _gauge_rig(sitl, gravity: float, port: str, cables: int = 3):
    """Who hangs the loads: SITL's simulated bench (this command's own, or that of the `host sitl` board on the
    port, of `cables`), else the person at the terminal."""
    from host.board.gauges import PromptRig, SimulatedRig
    from host.firmware.sitl_bench import BenchClient

    prompt = PromptRig(gravity)
    if sitl:
        return SimulatedRig(sitl, prompt)
    if BenchClient.available(port):
        return SimulatedRig.remote(port, prompt, cables)
    return prompt


def cmd_tare(args) -> int:
    import json

    from host.board.gauges import CalibrationError, tare

    _check_port(args.port)  # before --json's folders are made
    if args.json:
        _writable_file(Path(args.json))
    with _connected(args.port, _baud(args), *_gauge_bench(args), calibrate=False) as (link, sitl):
        try:
            result = tare(link, _gauge_rig(sitl, 9.80665, args.port, link.cables), log2_samples=args.samples_log2, rail_low=args.rail_low,
                          save=args.save)
        except CalibrationError as exc:
            raise UserError(str(exc)) from None
    print("\n".join(result.table()))
    for line in result.warnings:
        _warn(line)
    print("stored on the board" if args.save else "in force until the board restarts (--save stores it)")
    if args.json:
        Path(args.json).write_text(json.dumps({"port": args.port, **result.as_dict()}, indent=1) + "\n")
        print(f"wrote {args.json}")
    return 0


def cmd_calibrate_gauges(args) -> int:
    import json

    from host.board.gauges import (STANDARD_GRAVITY, CalibrationError, calibrate_gauges, calibration_table, check_planned,
                             parse_loads, rail_warnings, save_calibration)

    gravity = args.gravity or STANDARD_GRAVITY
    try:
        loads = parse_loads(args.loads, gravity) if args.loads is not None else None
        if loads is not None:
            check_planned(loads)
    except ValueError as exc:
        raise UserError(f"--loads: {exc}") from None
    _check_port(args.port)  # before --json's folders are made
    if args.json:
        _writable_file(Path(args.json))
    with _connected(args.port, _baud(args), *_gauge_bench(args), calibrate=False) as (link, sitl):
        try:
            cal = calibrate_gauges(link, _gauge_rig(sitl, gravity, args.port, link.cables), loads, settle_s=args.settle,
                                   average_s=args.average, max_residual_N=args.max_residual)
            print("\n".join(calibration_table(cal)))
            for line in cal.warnings + (rail_warnings(cal, args.rail_low) if args.save else []):
                _warn(line)
            if args.save and not cal.problems:
                after = save_calibration(link, cal, rail_low=args.rail_low)
                print("stored on the board: " + "; ".join(
                    f"cable {k + 1} {after.counts_per_N[k]:.3f} counts/N, zero {after.zero_counts[k]:.2f}, low rail "
                    f"{after.rail_low[k]}" for k in range(len(after.counts_per_N))))
        except CalibrationError as exc:
            raise UserError(str(exc)) from None
    if args.json:  # a refused fit too: its numbers say what went wrong
        doc = {"port": args.port, "loads": args.loads, "gravity": gravity, **cal.as_dict()}
        Path(args.json).write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {args.json}")
    if cal.problems:
        for line in cal.problems[1:]:
            print(f"problem: {line}", file=sys.stderr)
        raise UserError(cal.problems[0])
    if not args.save:
        print("not written to the board (--save writes and stores it)")
    return 0


def register(sub) -> None:
    """Adds this group's commands to `host`'s subcommands."""
    uw = sub.add_parser("upload-weights", help="send a weight blob (or a model file) to the firmware and activate it")
    uw.add_argument("weights", help="weights.bin from host export-weights, or a .pt model file")
    uw.add_argument("--port", required=True, help="serial port, socket:// URL, or 'sitl'")
    baud_arg(uw)
    uw.set_defaults(func=cmd_upload_weights)
    rn = sub.add_parser("run", help="put the firmware in a mode: idle, compliant or hold")
    rn.add_argument("mode", choices=("idle", "compliant", "hold"), help="idle holds home, compliant runs the "
                    "deadband law on the model's F_ext, hold keeps the last command (collect mode is host "
                    "collect --port's own)")
    rn.add_argument("--port", required=True, help="serial port, socket:// URL, or 'sitl'")
    baud_arg(rn)
    rn.add_argument("--beta", type=_positive(float), help="controller gain in mm/s per N (default 5)")
    motion_args(rn)
    rn.add_argument("--boot", action="store_true", help="also make this the mode entered at power-up")
    rn.add_argument("--save", action="store_true", help="store the parameters in flash (the board must be idle; on a "
                    "board --home is required: the servos start there at power-on)")
    rn.add_argument("--seconds", type=_positive(float), help="wait this long and report F_ext")
    rn.set_defaults(func=cmd_run)
    mo = sub.add_parser("monitor", help="live view of the firmware's telemetry")
    mo.add_argument("--port", required=True, help="serial port, socket:// URL, or 'sitl'")
    baud_arg(mo)
    mo.add_argument("--seconds", type=_positive(float), help="stop after this many seconds")
    mo.add_argument("--interval", type=_positive(float), default=0.2, help="seconds between lines")
    mo.add_argument("--record", metavar="OUT", help="also write every telemetry frame, as it arrives, to OUT.mcap "
                    "(ROS 2 and Foxglove schemas for Foxglove and PlotJuggler; from 'sitl' with the robot in 3-D; "
                    "needs the 'mcap' extra) or OUT.csv")
    mo.add_argument("--overwrite", action="store_true", help="replace --record's and --rrd's files if they exist")
    mo.add_argument("--view", action="store_true", help="stream every frame to rerun's web viewer, served on this "
                    "machine: per cable tension, F_int, F_ext, command and deadband, the mode and faults as events; "
                    "from 'sitl' the robot's backbone in 3-D too (needs the 'view' extra)")
    mo.add_argument("--rrd", metavar="FILE", help="with --view, also save the stream to FILE (.rrd: `rerun FILE`)")
    mo.add_argument("--web-port", type=_tcp_port, metavar="PORT", help="with --view, the web viewer's port (default: a free one)")
    mo.add_argument("--open", action="store_true", help="with --view, open the viewer in this machine's browser")
    mo.add_argument("--lambda", dest="deadband", type=_deadband, metavar="A,B,C", help="with --view, the deadband "
                    "to draw around F_ext, N per cable (one value: all three); the board does not report it")
    mo.set_defaults(func=cmd_monitor)
    dr = sub.add_parser("doctor", help="wiring and sanity check of a board in idle mode: each servo moves a little "
                        "and its own gauge must answer with the right sign; gauge noise and range, loop timing, "
                        "weight slots; exit 1 with one line per problem")
    dr.add_argument("--port", required=True, help="serial port, socket:// URL, or 'sitl'")
    baud_arg(dr)
    dr.add_argument("--json", metavar="PATH", help="also write the checks and their numbers to PATH")
    dr.add_argument("--excursion", type=_positive(float), default=0.4, metavar="MM",
                    help="take-up and let-out of each cable about home, at most 2 (default %(default)s mm)")
    dr.add_argument("--noise-limit", type=_positive(float), default=0.1, metavar="N",
                    help="largest rms gauge noise at rest (default %(default)s N)")
    dr.add_argument("--clear-fault", action="store_true",
                    help="clear a latched fault first (once its cause is fixed); the checks show whether it returns")
    dr.set_defaults(func=cmd_doctor)
    ta = sub.add_parser("tare", help="zero each cable's gauge from the board's own readings, the cables unloaded "
                        "(unhooked from the robot, or slack); the gains stay")
    gauge_port_args(ta)
    ta.add_argument("--samples-log2", type=int, choices=range(0, 17), default=14, metavar="N",
                    help="average 2^N raw 20 kHz samples per cable, 0..16 (default %(default)s: 0.8 s)")
    ta.set_defaults(func=cmd_tare)
    cb = sub.add_parser("calibrate", help="calibrations with known loads").add_subparsers(dest="calibrate_command",
                                                                                         required=True)
    cg = cb.add_parser("gauges", help="gain and zero of each cable's gauge by least squares from known loads (masses "
                       "hung on the unhooked cable, or a spring scale), each cable in turn; a table with residuals")
    gauge_port_args(cg)
    cg.add_argument("--loads", metavar="LIST", help="the loads, hung on each cable in turn, e.g. 0,5,10,20 (N) or "
                    "0,0.5,1,2kg or 0,500g,1kg; you are asked to hang each and press Enter. Without it you type "
                    "each load as you hang it. At least 3 distinct loads per cable")
    cg.add_argument("--gravity", type=_positive(float), metavar="M/S2",
                    help="turns masses into newtons (default 9.80665, standard gravity)")
    cg.add_argument("--settle", type=_at_least(0.0, float), default=1.0, metavar="S",
                    help="robot time to wait after each load is hung (default %(default)s s)")
    cg.add_argument("--average", type=_positive(float), default=2.0, metavar="S",
                    help="robot time the reading is averaged over at each load (default %(default)s s)")
    cg.add_argument("--max-residual", type=_positive(float), metavar="N",
                    help="largest distance of a point from the fitted line (default 2 %% of the load span, at least "
                         "0.05 N)")
    cg.set_defaults(func=cmd_calibrate_gauges)
