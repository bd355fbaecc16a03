"""The `host` command line: thin wrappers over the library, one clear line and a non-zero exit on bad input."""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import sys
from pathlib import Path

EXIT_USAGE = 2


class UserError(Exception):
    """A problem with what the user asked for; printed as one line."""


def _writable_dir(path: Path) -> Path:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create output directory '{path}': {exc.strerror}") from None
    if not os.access(path, os.W_OK):
        raise UserError(f"output directory '{path}' is not writable")
    return path


@contextlib.contextmanager
def _output_dir(path: Path, create: bool = True):
    """`path` for a command's outputs, created unless `create` is false (the command makes it itself); if the
    command then fails, the directories missing before and still empty are removed again, so a refused command
    leaves nothing behind. A directory holding anything stays."""
    missing = []
    here = path.absolute()
    while not here.exists() and here != here.parent:
        missing.append(here)
        here = here.parent
    if create:
        _writable_dir(path)
    try:
        yield path
    except BaseException:
        for directory in missing:  # the deepest first; rmdir refuses a directory that holds data
            try:
                directory.rmdir()
            except OSError:
                break
        raise


def _probe_file(path: Path, flag: str) -> Path:
    """Checks up front that a file can be made at `path` (its directory exists), so a long job does not fail at its
    end; the probe file is removed again."""
    probe = (path.parent if str(path.parent) else Path(".")) / f".{path.name}.{os.getpid()}.probe"
    try:
        probe.open("x").close()
        probe.unlink()
    except OSError as exc:
        raise UserError(f"{flag} '{path}' cannot be written: {exc.strerror}") from None
    return path


def _writable_file(path: Path) -> Path:
    _writable_dir(path.parent if str(path.parent) else Path("."))
    if path.exists() and (path.is_dir() or not os.access(path, os.W_OK)):
        raise UserError(f"cannot write '{path}'")
    return path


def _robot_config(args):
    from host.sim.config import load_config

    return load_config(args.robot_config)


def _speeds(text: str) -> tuple[float, ...]:
    try:
        speeds = tuple(float(s) for s in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"speeds must be numbers separated by commas, not '{text}'") from None
    if not speeds or any(not (s > 0) for s in speeds):
        raise argparse.ArgumentTypeError("speeds must be positive (mm/s)")
    return speeds


def _positive(kind):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
        if not value > 0:
            raise argparse.ArgumentTypeError(f"must be positive, not {text}")
        return value

    return parse


def _numbers(text: str, what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what}, not '{text}'") from None
    if not all(abs(v) < float("inf") for v in values):  # also refuses nan
        raise argparse.ArgumentTypeError(f"{what}, not '{text}'")
    return values


def _per_cable(text: str, not_numbers: str, wrong_shape: str, positive: bool = False) -> tuple[float, float, float]:
    """A,B,C, one value per cable, or one value for all three; `positive` refuses zero and below."""
    values = _numbers(text, not_numbers)
    if len(values) not in (1, 3) or (positive and not all(v > 0 for v in values)):
        raise argparse.ArgumentTypeError(f"{wrong_shape}, not '{text}'")
    return values * 3 if len(values) == 1 else values


def _home(text: str) -> tuple[float, float, float]:
    """--home A,B,C: the take-up in mm of each cable (one value: the same for all three)."""
    return _per_cable(text, "home must be A,B,C (mm per cable) or one take-up in mm for all three",
                      "home must be A,B,C (mm per cable) or one take-up for all three")


def _deadband(text: str) -> tuple[float, float, float]:
    """--lambda A,B,C: a deadband in N per cable (one value: all three), each positive."""
    return _per_cable(text, "lambda must be A,B,C (N per cable) or one value for all three",
                      "lambda must be A,B,C or one value, positive newtons", positive=True)


def _travel(text: str) -> tuple[float, float]:
    values = _numbers(text, "travel must be MIN,MAX in mm")
    if len(values) != 2:
        raise argparse.ArgumentTypeError(f"travel must be MIN,MAX in mm, not '{text}'")
    return values


def _motion(args):
    """(home or None, travel, speed) of --home, --travel, --speed, checked together: one line if they make no sense."""
    from host.commands import check_motion

    try:
        check_motion(args.home, args.travel, args.speed)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    return args.home, args.travel, args.speed


def _motion_given(args) -> bool:
    return args.home is not None or args.travel != DEFAULT_TRAVEL or args.speed != DEFAULT_SPEED


DEFAULT_TRAVEL = (0.0, 60.0)  # mm, params_message's
DEFAULT_SPEED = 20.0  # mm/s


SAMPLE_RATE_HZ = 20_000  # the gauges' sample rate (host.sitl's, the firmware's): a control rate divides it


def _control_rate(text: str) -> int:
    """--rate of the firmware's control loop: a whole number of Hz dividing the 20 kHz sample rate."""
    try:
        rate = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number of Hz, not '{text}'") from None
    if rate < 1 or SAMPLE_RATE_HZ % rate:
        raise argparse.ArgumentTypeError(f"must divide {SAMPLE_RATE_HZ} Hz (e.g. 100, 500, 1000), not {text}")
    return rate


def _at_least(minimum, kind=int):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
        if not value >= minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, not {text}")
        return value

    return parse


def cmd_sim_sweep(args) -> int:
    from host.sim import SimulatedRobot
    from host.sim.sweep import phenomena, run_sweep, write_outputs

    named = _named_plant(args, "--robot-config", "--sensor")
    cfg = _robot_config(args)
    out = _writable_dir(Path(args.out))
    make = ((lambda: _make_plant(named, args.seed)) if named else
            (lambda: SimulatedRobot(cfg, seed=args.seed, sensor=args.sensor)))
    runs = run_sweep(make, speeds=args.speeds, amplitude=args.amplitude)
    metrics = phenomena(runs, amplitude=args.amplitude)
    paths = write_outputs(runs, metrics, out)
    print(f"{'speed [mm/s]':>12} {'hysteresis [N]':>15} {'dev. from q-s [N]':>18} {'overshoot rev. [N]':>19} {'overshoot stop [N]':>19}")
    for key, m in metrics["speeds"].items():
        print(f"{key:>12} {m['hysteresis_offset_N']:>15.2f} {m['deviation_from_quasi_static_rms_N']:>18.2f} "
              f"{m['overshoot_after_reversal_N']:>19.2f} {m['overshoot_at_stop_N']:>19.2f}")
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


def cmd_sim_params(args) -> int:
    cfg = _robot_config(args)
    for key, p in cfg.params.items():
        value = list(p.value) if isinstance(p.value, tuple) else p.value
        print(f"{key:<36} {str(value):>22} {p.unit:<10} {p.source}")
    return 0


def cmd_bench_sim(args) -> int:
    from host.bench import SIM_TABLE, bench_sim, print_table, write_json

    cfg = _robot_config(args)
    if args.json:
        _writable_file(Path(args.json))
    result = bench_sim(cfg, hours=args.hours, repeat=args.repeat, seed=args.seed)
    print_table(result, SIM_TABLE)
    if args.json:
        write_json(result, args.json)
        print(f"wrote {args.json}")
    return 0


def _band(text: str):
    from host.surface import BandError, TensionBand

    try:
        low, high = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"band must be LOW,HIGH in newtons, not '{text}'") from None
    band = TensionBand(low, high)
    try:  # what the band says of itself; the robot's safe force is checked once the robot is known
        band.validate(float("inf"))
    except BandError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return band


def simulator_factory(cfg, sensor: str = "fast"):
    """plant_factory(seed, run) for the built-in simulator: each run of a recording gets its own derived seed."""
    import numpy as np

    from host.sim import SimulatedRobot

    def factory(seed: int, run: int):
        run_seed = int(np.random.SeedSequence([seed, run]).generate_state(1)[0])
        return SimulatedRobot(cfg, seed=run_seed, sensor=sensor)

    return factory


def _named_plant(args, *excluded: str):
    """The plant class --plant names (host.plant.load_plant), or None; one line if it names nothing usable or comes
    with options that configure another plant (`excluded`, as typed: "--robot-config", "--sensor", "--port")."""
    spec = getattr(args, "plant", None)
    if not spec:
        return None
    from host.plant import PlantSpecError, load_plant

    for flag in excluded:
        value = getattr(args, flag.lstrip("-").replace("-", "_"), None)
        if value not in (None, False) and not (flag == "--sensor" and value == "fast"):
            raise UserError(f"--plant and {flag} do not go together: {flag} configures the built-in simulator"
                            if flag != "--port" else "--plant and --port do not go together: give one robot")
    try:
        return load_plant(spec)
    except PlantSpecError as exc:
        raise UserError(str(exc)) from None


def _make_plant(named, seed: int):
    from host.plant import PlantSpecError, make_plant

    try:
        return make_plant(named, seed)
    except PlantSpecError as exc:
        raise UserError(str(exc)) from None
    except (TypeError, ValueError) as exc:
        raise UserError(f"--plant: the plant could not be made: {exc}") from None


def plant_factory_for(args):
    """The robot a command talks to: a serial port when --port is given, a plant --plant names, else the built-in
    simulator."""
    named = _named_plant(args, "--port", "--robot-config")
    if named is not None:
        if _motion_given(args):
            raise UserError("--home, --travel and --speed set a board's motion: they need --port (a board or 'sitl')")
        import numpy as np

        def factory(seed: int, run: int):  # each run its own derived seed, as for the built-in simulator
            return _make_plant(named, int(np.random.SeedSequence([seed, run]).generate_state(1)[0]))

        return factory
    if getattr(args, "port", None):
        from host.serial_plant import serial_plant_factory

        _check_port(args.port)
        home, travel, speed = _motion(args)
        return serial_plant_factory(args.port, _robot_config(args), baudrate=_baud(args), home_mm=home,
                                    q_range_mm=travel, max_speed_mm_s=speed)
    if _motion_given(args):
        raise UserError("--home, --travel and --speed set a board's motion: they need --port (a board or 'sitl')")
    return simulator_factory(_robot_config(args))


def _warn(line: str) -> None:
    print(f"warning: {line}", file=sys.stderr)


def _check_port(port: str) -> None:
    """Refuses only a --port that names a filesystem path which is not there: 'sitl', pyserial URLs (loop://,
    socket://, rfc2217://, spy://...) and bare device names such as Windows' COM3 go to pyserial, whose own error
    is clearer than a guess of ours."""
    if port == "sitl" or "://" in port:
        return
    looks_like_path = ("/" in port or "\\" in port) and not port.startswith("\\\\.\\")  # \\.\COM10: a device
    if looks_like_path and not os.path.exists(port):
        raise UserError(f"--port '{port}' does not exist (give a serial device, a pyserial URL such as "
                        "socket://HOST:PORT, or 'sitl')")


def _baud(args) -> int:
    """--baud, else the board images' line rate (firmware/protocol/messages.toml link_baud)."""
    from host.protocol_messages import LINK_BAUD

    return getattr(args, "baud", None) or LINK_BAUD


@contextlib.contextmanager
def _connected(port: str, baud: int | None = None, config=None, scenario=None):
    """(Link, Sitl or None) for --port at `baud` (default: the boards' rate), handshaken; 'sitl' starts the
    software-in-the-loop firmware for this command (its robot from `config`, what happens to it from `scenario`).
    Link failures inside the block become one-line errors; both are closed on the way out."""
    from host import protocol_messages as pm
    from host.link import Link, LinkError, slot_report
    from host.serial_plant import open_port
    from host.weights_blob import BlobError

    _check_port(port)
    name, sitl = open_port(port, config=config, scenario=scenario)
    link = None
    try:
        link = Link(name, baudrate=baud or pm.LINK_BAUD)
        report = slot_report(link.handshake())
        if report:
            print(f"warning: {report}", file=sys.stderr)
        yield link, sitl
    except (LinkError, BlobError) as exc:
        raise UserError(str(exc)) from None
    finally:
        if link is not None:
            link.close()
        if sitl:
            sitl.close()


def cmd_sitl(args, qemu: bool = False) -> int:
    import time

    from host.sitl import Sitl, SitlError

    try:
        sitl = Sitl(rate_hz=args.rate, seed=args.seed, config=_robot_config(args),
                    flash=None if qemu else args.flash, qemu=qemu)
    except SitlError as exc:
        raise UserError(str(exc)) from None
    what = "STM32F405 image under QEMU" if qemu else "SITL firmware"
    print(f"{what} on {sitl.port} ({args.rate} Hz control, 20 kHz sensors from the simulator); Ctrl-C stops",
          flush=True)
    try:
        while sitl.error is None and (args.seconds is None or sitl.tick < args.seconds * args.rate):
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        sitl.close()
    if sitl.error:
        raise UserError(f"{what} stopped: {sitl.error}")
    return 0


def cmd_qemu(args) -> int:
    from host.qemu import QemuError
    from host.xbuild import XbuildError

    try:
        return cmd_sitl(args, qemu=True)
    except (QemuError, XbuildError) as exc:
        raise UserError(str(exc).splitlines()[0]) from None


def cmd_xbuild(args) -> int:
    from host.bench import write_json
    from host.xbuild import STM32_ENVS, XbuildError, build

    if args.json:
        _writable_file(Path(args.json))
    envs = args.env or list(STM32_ENVS)
    rows = {}
    print(f"{'env':<24} {'flash [B]':>10} {'RAM [B]':>9} {'text':>7} {'data':>6} {'bss':>7}  image")
    for env in envs:
        try:
            im = build(env)
        except XbuildError as exc:
            lines = str(exc).splitlines()
            if len(lines) > 1:  # the compiler's own messages, before our one-line summary
                print("\n".join(lines[1:]), file=sys.stderr)
            raise UserError(lines[0]) from None
        rows[env] = {"flash": im.flash, "ram": im.ram, "text": im.text, "data": im.data, "bss": im.bss,
                     "elf": _relative(im.elf), "bin": _relative(im.bin)}
        print(f"{env:<24} {im.flash:>10} {im.ram:>9} {im.text:>7} {im.data:>6} {im.bss:>7}  {im.bin}")
    if args.json:
        write_json({"benchmark": "xbuild", "images": rows}, args.json)
        print(f"wrote {args.json}")
    return 0


def _relative(path: Path) -> str:
    from host.firmware import ROOT

    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def cmd_flash(args) -> int:
    import subprocess

    from host.export_weights import export
    from host.firmware import ROOT, pio_env, pio_executable
    from host.xbuild import BOARD_ENVS, XbuildError, build

    if args.env not in BOARD_ENVS:
        raise UserError(f"--env must be one of {', '.join(BOARD_ENVS)}, not '{args.env}'")
    _model_file(args.model)
    weights = ROOT / ".pio" / "flash" / args.env / "weights"
    weights.mkdir(parents=True, exist_ok=True)
    summary = export(args.model, weights, args.data, evaluate=False, warn=_warn)
    header = weights / "default_weights.h"
    print(f"LSTM-{summary['hidden']} weights (sha256 {summary['blob_sha256']}) compiled into the {args.env} image")
    try:  # the offline image first, so there is one to flash by other means whatever PlatformIO does
        im = build(args.env, out_dir=ROOT / ".pio" / "flash" / args.env / "xbuild",
                   defines={"TC_DEFAULT_WEIGHTS_HEADER": f'"{header}"'})
        print(f"image: {im.elf} (flash {im.flash} B, RAM {im.ram} B); DfuSe upload file {im.dfu}")
    except XbuildError as exc:
        print(f"note: {str(exc).splitlines()[0]}", file=sys.stderr)
        im = None
    if args.no_upload:
        return 0
    # the same define for PlatformIO, whose build flags pass through a shell: the quotes escaped
    env = pio_env({"PLATFORMIO_BUILD_FLAGS": f'-DTC_DEFAULT_WEIGHTS_HEADER=\\"{header}\\"'})
    r = subprocess.run([pio_executable(), "run", "-e", args.env, "-t", "upload"], cwd=ROOT, env=env,
                       capture_output=True, text=True)
    if r.returncode != 0:
        text = r.stdout + r.stderr
        if "HTTPClientError" in text or "Could not resolve" in text or "registry" in text.lower():
            where = f"; flash the image yourself, keeping the stored parameters: {_manual_upload(args.env, im)}" \
                if im else ""
            raise UserError(f"PlatformIO cannot reach its registry to install the ststm32 platform{where}")
        tail = "\n".join(text.strip().splitlines()[-12:])
        print(tail, file=sys.stderr)
        raise UserError(f"pio run -e {args.env} -t upload failed (its output is above)")
    print(f"flashed {args.env}")
    return 0


def _manual_upload(env: str, im) -> str:
    """The command that uploads an offline image without erasing the parameter sectors 1-2 (host/flash_image.py):
    the DfuSe file over the ROM's USB DFU loader, or one st-flash write per flash region over an ST-LINK."""
    if env == "adafruit_feather_f405":
        return f"dfu-util -d 0483:df11 -a 0 -s :leave -D {im.dfu} (BOOT0 high, then reset)"
    writes = [f"st-flash {'--reset ' if k == len(im.region_bins) - 1 else ''}write {path} 0x{address:08x}"
              for k, (path, address) in enumerate(im.region_bins)]
    return " && ".join(writes) + f", or openocd -f board/st_nucleo_f4.cfg -c \"program {im.elf} verify reset exit\""


def cmd_fuzz(args) -> int:
    from host.fuzz import CORPUS, FuzzError, run

    if args.runs is None and args.seconds is None:
        raise UserError("give --runs N or --seconds S")
    corpus = Path(args.corpus) if args.corpus else CORPUS
    try:
        result = run(runs=args.runs, seconds=args.seconds, corpus=corpus, grow_corpus=not args.keep_corpus)
    except FuzzError as exc:
        raise UserError(str(exc).splitlines()[0]) from None
    print(f"{result.runs} executions in {result.seconds:.0f} s, corpus {result.corpus_files} inputs")
    if result.crashed:
        print(result.output_tail, file=sys.stderr)
        raise UserError("the fuzz target failed: its report is above, the input under .pio/fuzz/work/")
    return 0


def cmd_bench_soak(args) -> int:
    from host.bench import SOAK_TABLE, bench_soak, print_table, write_json

    if args.json:
        _writable_file(Path(args.json))
    if args.rate < 1 or 20000 % args.rate:
        raise UserError(f"--rate must divide 20000 Hz, not {args.rate}")
    result = bench_soak(hours=args.hours, rate_hz=args.rate, seed=args.seed)
    print_table(result, SOAK_TABLE)
    if args.json:
        write_json(result, args.json)
        print(f"wrote {args.json}")
    return 1 if result["frames_lost"] or result["undecodable_frames"] else 0


def cmd_bench_firmware(args) -> int:
    from host.bench import write_json
    from host.budget import bench_firmware, print_budget
    from host.xbuild import XbuildError

    if args.json:
        _writable_file(Path(args.json))
    try:
        result = bench_firmware()
    except XbuildError as exc:
        raise UserError(str(exc).splitlines()[0]) from None
    print_budget(result)
    if args.json:
        write_json(result, args.json)
        print(f"wrote {args.json}")
    return 0


def cmd_upload_weights(args) -> int:
    from host.commands import upload_weights

    _check_port(args.port)  # both checked before SITL starts or a board is touched
    blob = _read_blob(args.weights, warn=_warn)
    with _connected(args.port, _baud(args)) as (link, _):
        info = upload_weights(link, blob)
    print(f"uploaded LSTM-{info.hidden} ({info.size} bytes, model {info.model_id.hex()}) and activated it")
    return 0


def cmd_run(args) -> int:
    from host import protocol_messages as pm
    from host.commands import (BETA_MM_S_N, board_home, check_motion, params_message, region_warning, request,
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


def cmd_monitor(args) -> int:
    import time

    from host import protocol_messages as pm
    from host.commands import board_region, fault_names
    from host.link import version_text

    def row(values, scale, fmt):
        return " ".join(format(v / scale, fmt) for v in values)

    with _connected(args.port, _baud(args)) as (link, _):
        hello = link.hello
        print(f"firmware {version_text(hello.firmware_version)}, LSTM-{hello.hidden}, {hello.control_rate_hz} Hz, "
              f"model {bytes(hello.model_id).hex()[:12]}, "
              + ("training region bounded" if board_region(hello) else "no training region (unbounded)"))
        if hello.servo == pm.Servo.OFF:
            print("servos off: no home pose stored, so no pulses until one is set (host run idle --home A,B,C --save)")
        print(f"{'tick':>9} {'mode':>9} {'faults':>6} | {'tension [N]':^20} | {'F_int [N]':^20} | {'F_ext [N]':^20} | "
              f"{'command [mm]':^23} | flags (region: a move out of the training region held)")
        started = time.monotonic()
        try:
            while args.seconds is None or time.monotonic() - started < args.seconds:
                t = link.wait_telemetry(1, timeout=5)[-1]
                line = (f"{t.tick:>9} {pm.Mode(t.mode).name.lower():>9} {t.faults:>6x} | "
                        f"{row(t.tension_mN, 1e3, '6.2f')} | {row(t.f_int_mN, 1e3, '6.2f')} | "
                        f"{row(t.f_ext_mN, 1e3, '6.2f')} | {row(t.command_nm, 1e6, '7.3f')} | {fault_names(t.faults)}")
                print(line, end="\r" if sys.stdout.isatty() else "\n", flush=True)
                time.sleep(args.interval)
        except KeyboardInterrupt:
            pass
    print()
    return 0


def cmd_doctor(args) -> int:
    import json

    from host import protocol_messages as pm
    from host.commands import params_message, wait_at_home
    from host.doctor import DoctorError, DoctorSettings, print_report, timed_run
    from host.link import LinkError

    if args.excursion > 2.0:
        raise UserError(f"--excursion must be at most 2 mm (a small, safe move), not {args.excursion:g}")
    if args.json:
        _writable_file(Path(args.json))
    settings = DoctorSettings(excursion_mm=args.excursion, noise_limit_N=args.noise_limit, cycle_hz=args.cycle_hz)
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
    cables the command unhooks and loads itself (host.sitl.GaugeRig); (None, None) for a board."""
    if args.port != "sitl":
        return None, None
    from host.sitl import GaugeRig

    return _robot_config(args), GaugeRig()


def _gauge_rig(sitl, gravity: float):
    """Who hangs the loads: SITL's simulated bench, else the person at the terminal."""
    from host.gauges import PromptRig, SimulatedRig

    prompt = PromptRig(gravity)
    return SimulatedRig(sitl, prompt) if sitl else prompt


def cmd_tare(args) -> int:
    import json

    from host.gauges import CalibrationError, tare

    if args.json:
        _writable_file(Path(args.json))
    with _connected(args.port, _baud(args), *_gauge_bench(args)) as (link, sitl):
        try:
            result = tare(link, _gauge_rig(sitl, 9.80665), log2_samples=args.samples_log2, rail_low=args.rail_low,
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

    from host.gauges import (STANDARD_GRAVITY, CalibrationError, calibrate_gauges, calibration_table, check_planned,
                             parse_loads, rail_warnings, save_calibration)

    gravity = args.gravity or STANDARD_GRAVITY
    try:
        loads = parse_loads(args.loads, gravity) if args.loads is not None else None
        if loads is not None:
            check_planned(loads)
    except ValueError as exc:
        raise UserError(f"--loads: {exc}") from None
    if args.json:
        _writable_file(Path(args.json))
    with _connected(args.port, _baud(args), *_gauge_bench(args)) as (link, sitl):
        try:
            cal = calibrate_gauges(link, _gauge_rig(sitl, gravity), loads, settle_s=args.settle,
                                   average_s=args.average, max_residual_N=args.max_residual)
            print("\n".join(calibration_table(cal)))
            for line in cal.warnings + (rail_warnings(cal, args.rail_low) if args.save else []):
                _warn(line)
            if args.save and not cal.problems:
                after = save_calibration(link, cal, rail_low=args.rail_low)
                print("stored on the board: " + "; ".join(
                    f"cable {k + 1} {after.counts_per_N[k]:.3f} counts/N, zero {after.zero_counts[k]:.2f}, low rail "
                    f"{after.rail_low[k]}" for k in range(3)))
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


def cmd_collect(args) -> int:
    from host.collect import CollectionError, collect
    from host.recording import RecordingError
    from host.surface import BandError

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

    from host.data import format_summary, summarize
    from host.recording import RecordingError

    try:
        summary = summarize(args.recording)
    except RecordingError as exc:
        raise UserError(str(exc)) from None
    print(json.dumps(summary, indent=1) if args.json else format_summary(summary))
    return 0


def cmd_bench_collect(args) -> int:
    from host.bench import COLLECT_TABLE, bench_collect, print_table, write_json

    cfg = _robot_config(args)
    if args.json:
        _writable_file(Path(args.json))
    result = bench_collect(simulator_factory(cfg), hours=args.hours, repeat=args.repeat)
    print_table(result, COLLECT_TABLE)
    if args.json:
        write_json(result, args.json)
        print(f"wrote {args.json}")
    return 0




def cmd_train(args) -> int:
    from host.train import DataError, TrainConfig, load_dataset, train

    cfg = TrainConfig(arch=args.arch, hidden=args.hidden, seq=args.seq, epochs=args.epochs, batch=args.batch,
                      optimizer=args.optimizer, lr=args.lr, seed=args.seed, threads=args.threads, ema=args.ema,
                      deadband=args.deadband, state_noise=args.state_noise)
    if args.ema is not None and not 0.0 <= args.ema < 1.0:
        raise UserError(f"--ema must be in [0, 1), got {args.ema}")
    out = _model_out(args.out)
    ckpt = out.with_suffix(".ckpt")  # where train() checkpoints every epoch
    if args.resume and args.overwrite:
        raise UserError("give --resume or --overwrite, not both")
    if args.resume and not ckpt.exists():
        raise UserError(f"--resume: there is no checkpoint '{ckpt}' to continue from (one is written every epoch "
                        "and removed when training finishes)")
    if not args.resume and not args.overwrite:  # hours of training are not replaced by accident
        if out.exists():
            raise UserError(f"--out: model file '{out}' exists; give --overwrite to replace it, or another --out")
        if ckpt.exists():
            raise UserError(f"--out: '{ckpt}' holds an unfinished run; give --resume to continue it, or --overwrite "
                            "to start afresh")
    with _output_dir(out.parent if str(out.parent) else Path(".")):
        _probe_file(out, "--out")  # before an epoch is spent
        try:
            data = load_dataset(args.data)
            for w in data.warnings:
                print(f"host: warning: {w}", file=sys.stderr)
            independent = [load_dataset(path, min_seconds=0.0) for path in args.independent]
            file = train(cfg, data, out, resume=args.resume, progress=not args.quiet, independent=independent)
        except DataError as exc:
            raise UserError(str(exc)) from None
    v = file["validation"]
    print(f"{cfg.arch}-{cfg.hidden} seq {cfg.seq}: validation MAE streaming {v['streaming']['mae_N']:.3f} N "
          f"({v['streaming']['mae_kg']:.4f} kg), windowed {v['windowed']['mae_N']:.3f} N; "
          f"deadband {', '.join(f'{x:.2f}' for x in file['deadband_N'])} N ({file['deadband']['method']}); "
          f"{file['train_seconds']:.0f} s")
    for other in file["independent_validation"]:
        print(f"independent recording {other['recording']['path']}: streaming MAE {other['mae_N']:.3f} N "
              f"({other['mae_N'] / v['streaming']['mae_N']:.2f}x the validation block)")
    print(f"wrote {out}")
    return 0


def _model_out(text: str) -> Path:
    """host train's --out: '.pt' appended unless the name already ends in it, so a dotted name such as
    lstm64-lr1.5e-3 keeps every dot."""
    path = Path(text)
    if text.endswith(("/", os.sep)) or path.is_dir():
        raise UserError(f"--out '{text}' is a directory: give a model file name, e.g. {path / 'lstm64'}")
    return path if path.suffix == ".pt" else path.with_name(path.name + ".pt")


def _model_file(text: str) -> str:
    """A model argument checked before anything is created or loaded: a file, and not the weight blob exported
    from one (the two are easy to mix up: upload-weights and experiment take either)."""
    from host.weights_blob import MAGIC

    path = Path(text)
    if path.is_dir():
        raise UserError(f"'{text}' is a directory, not a model file (host train writes NAME.pt)")
    if not path.exists():
        raise UserError(f"no model file '{text}': it does not exist")
    with path.open("rb") as fh:
        if fh.read(len(MAGIC)) == MAGIC:
            raise UserError(f"'{text}' is a weight blob (host export-weights' weights.bin), not a model file: give "
                            "the .pt model it was exported from")
    return text


def _load_model_for(model_path, rec_path):
    from host.train import check_same_robot, load_dataset, load_model

    _model_file(model_path)
    model, file = load_model(model_path)
    data = load_dataset(rec_path) if rec_path else None
    if data is not None:
        check_same_robot(file, data)
    return model, file, data


def cmd_compare(args) -> int:
    import tempfile

    from host.compare import ROWS, markdown_table, run_compare, selects, write_outputs
    from host.train import DataError, load_dataset

    for word in args.only or ():  # a typo would otherwise train nothing, or everything
        if not any(selects(word, row) for row in ROWS):
            names = dict.fromkeys([r.name for r in ROWS] + [r.arch for r in ROWS])
            raise UserError(f"--only '{word}' names no row; rows are named {', '.join(map(repr, names))}")
    _writable_file(Path(args.json))
    try:
        data = load_dataset(args.data)
        with tempfile.TemporaryDirectory() as tmp:
            result = run_compare(data, Path(tmp), epochs_scale=args.epochs_scale, only=args.only, seed=args.seed,
                                 threads=args.threads, progress=not args.quiet)
    except DataError as exc:
        raise UserError(str(exc)) from None
    result["command"] = "host " + " ".join(sys.argv[1:]) if sys.argv[0].endswith("host") else None
    png = write_outputs(result, Path(args.json))
    print(markdown_table(result))
    print(f"wrote {args.json}, {png}")
    return 0


def cmd_plot_predictions(args) -> int:
    from host.plots import plot_predictions
    from host.train import DataError

    try:
        model, file, data = _load_model_for(args.model, args.recording)
        numbers = plot_predictions(model, file, data, Path(args.out), seconds=args.seconds, start=args.start)
    except (DataError, ValueError) as exc:
        raise UserError(str(exc)) from None
    print(f"MAE over the plotted span {numbers['span_errors']['mae_N']:.3f} N; wrote {args.out}")
    return 0


def cmd_export_onnx(args) -> int:
    from host.export_onnx import export, parity
    from host.train import DataError

    try:
        model, file, data = _load_model_for(args.model, args.data)
    except DataError as exc:
        raise UserError(str(exc)) from None
    path = export(model, file, args.out)
    print(f"wrote {path}")
    if data is not None:
        a, b = data.validation[0]
        diff = parity(model, file, path, data.commands[a:min(b, a + args.check_ticks)])
        print(f"onnxruntime vs PyTorch over {min(b - a, args.check_ticks)} validation ticks: max |diff| {diff:.2e} N")
        if diff > 1e-4:
            raise UserError(f"ONNX parity {diff:.2e} N exceeds 1e-4 N")
    return 0


def cmd_export_weights(args) -> int:
    from host.export_weights import DEFAULT_OUT, export

    _model_file(args.model)
    out = DEFAULT_OUT if args.firmware else Path(args.out)
    with _output_dir(out):
        summary = export(args.model, out, args.data, evaluate=not args.no_eval, region_from=args.region_from,
                         deadband=args.deadband, warn=_warn)
    print(f"LSTM-{summary['hidden']} -> {out}: weights.bin ({summary['blob_bytes']} bytes, sha256 "
          f"{summary['blob_sha256']}), default_weights.h, weights.json; cell Q{31 - summary['cell_frac']}."
          f"{summary['cell_frac']}, deadband {summary['deadband_mN']} mN")
    qr = summary.get("quantization")
    if qr:
        peer = qr.get("peer_over_float")
        print(f"validation MAE over {qr['points']} points: float {qr['float']['mae_N']:.4f} N, fixed point "
              f"{qr['fixed']['mae_N']:.4f} N ({qr['fixed_over_float']:.4f}x)"
              + (f", PyTorch dynamic int8 {qr['peer_torch_dynamic_int8']['mae_N']:.4f} N ({peer:.4f}x)" if peer else ""))
    return 0


def _blob_bytes(path: Path, warn=_warn) -> bytes:
    """The bytes of a weight blob: weights.bin as it is, or a .pt model file exported first (formats from its stored
    calibration)."""
    import tempfile

    if path.suffix != ".pt":
        return path.read_bytes()
    from host.export_weights import export

    with tempfile.TemporaryDirectory() as tmp:
        export(path, tmp, evaluate=False, warn=warn)
        return (Path(tmp) / "weights.bin").read_bytes()


def _read_blob(weights: str, warn=None) -> bytes:
    """A weight blob from weights.bin, or exported from a .pt model file; checked, one line if it is bad."""
    from host.weights_blob import BlobError, check

    path = Path(weights)
    if path.is_dir():
        raise UserError(f"cannot read weights '{weights}': it is a directory (give weights.bin or a .pt model file)")
    if not path.is_file():
        raise UserError(f"cannot read weights '{weights}': it does not exist")
    try:
        blob = _blob_bytes(path, warn=warn)
        check(blob)
    except OSError as exc:
        raise UserError(f"cannot read weights '{weights}': {exc.strerror}") from None
    except (BlobError, ValueError, KeyError, RuntimeError) as exc:
        raise UserError(f"'{weights}': {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
    return blob


def cmd_experiment(args) -> int:
    from host import experiments as E

    out = Path(args.out)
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


def _rest_cases(args) -> list:
    """The (robot, weights) pairs of `host bench rest`: --case NAME:ROBOT_TOML:WEIGHTS repeated, or one case from
    --robot-config with --weights or --model (both default: the default robot, the compiled-in model)."""
    from host.rest import RestCase
    from host.sim.config import load_config

    specs = []
    if args.case:
        if args.weights or args.model or args.robot_config:
            raise UserError("give either --case (repeatable) or --weights/--model/--robot-config, not both")
        for text in args.case:
            parts = text.split(":")
            if len(parts) != 3 or not parts[0]:
                raise UserError(f"--case must be NAME:ROBOT_TOML:WEIGHTS (either path may be empty), not '{text}'")
            specs.append(tuple(p or None for p in parts))
        names = [s[0] for s in specs]
        if len(set(names)) != len(names):
            raise UserError("--case names must differ")
    else:
        if args.weights and args.model:
            raise UserError("give --weights or --model, not both")
        specs.append(("default" if not args.robot_config else Path(args.robot_config).stem, args.robot_config,
                      args.weights or args.model))
    cases = []
    for name, robot, weights in specs:
        load_config(robot)  # ConfigError: one line naming the key
        cases.append(RestCase(name, robot, _read_blob(weights) if weights else None, weights))
    return cases


def cmd_bench_rest(args) -> int:
    from host.bench import write_json
    from host.rest import HEADER, RestError, bench_rest, format_row, format_summary

    if args.json:
        _writable_file(Path(args.json))
    if args.rate < 1 or 20000 % args.rate:
        raise UserError(f"--rate must divide 20000 Hz, not {args.rate}")
    cases = _rest_cases(args)
    print(HEADER, flush=True)
    try:
        result = bench_rest(cases, range(args.seeds), minutes=args.minutes, rate_hz=args.rate, jobs=args.jobs,
                            progress=lambda case, row: print(format_row(case.name, row), flush=True))
    except RestError as exc:
        raise UserError(str(exc)) from None
    print()
    for c in result["cases"]:
        print(format_summary(c))
    print(f"{result['robot_seconds'] / 60:.1f} min of robot time in {result['wall_seconds']:.0f} s; SITL "
          f"{result['sitl_realtime_factor']:.0f}x real time (median of the runs)")
    if args.json:
        write_json(result, args.json)
        print(f"wrote {args.json}")
    return 0 if result["passed"] else 1


def cmd_bench_train(args) -> int:
    from host.bench import TRAIN_TABLE, bench_train, print_table, write_json
    from host.train import DataError

    if args.json:
        _writable_file(Path(args.json))
    try:
        result = bench_train(args.data, args.reference, epochs=args.epochs, threads=args.threads,
                             candidate_path=args.candidate)
    except DataError as exc:
        raise UserError(str(exc)) from None
    print_table(result, TRAIN_TABLE)
    if args.json:
        write_json(result, args.json)
        print(f"wrote {args.json}")
    return 0


def cmd_evaluate(args) -> int:
    import time

    import torch

    from host import evaluate as E

    if args.suite and args.recordings:
        raise UserError("give recordings or --suite, not both")
    if not args.suite and not args.recordings:
        raise UserError("give one or more recordings to score the model on, or --suite")
    if args.robot_config and not args.suite:
        raise UserError("--robot-config applies to --suite only; a recording carries its own robot configuration")
    if args.plant and not args.suite:
        raise UserError("--plant applies to --suite only; a recording carries its own robot")
    named = _named_plant(args, "--robot-config")
    _model_file(args.model)
    for out in (args.json, args.png):
        if out:
            _writable_file(Path(out))
    torch.set_num_threads(1)  # a batch-1 LSTM gains nothing from more threads, and the machine is shared
    started = time.perf_counter()
    if args.suite:
        override = _robot_config(args) if args.robot_config else None
        try:
            result = E.run_suite(args.model, seeds=args.seeds, robot_config=override,
                                 plant=(lambda seed: _make_plant(named, seed)) if named else None)
        except ValueError as exc:  # a plant that refuses the suite's commands
            raise UserError(f"--plant: {exc}") from None
        numbers = result.numbers
        if named and not numbers["robot"]["matches_model"]:
            print("note: the plant is not the robot the model was trained on", file=sys.stderr)
        elif not numbers["robot"]["matches_model"]:
            print("note: the simulated robot differs from the model's training robot (sections: "
                  f"{', '.join(numbers['robot']['sections_differing'])})", file=sys.stderr)
        print(E.suite_table(numbers))
    else:
        numbers = E.evaluate_recordings(args.model, args.recordings)
        print(E.recordings_table(numbers))
        for r in numbers["recordings"]:
            what = ("an independent recording, scored whole" if r["independent"]
                    else "the model's training recording: only its validation block is scored")
            print(f"{r['recording']}: {what}")
            for line in r["warnings"]:
                print(f"host: warning: {line}", file=sys.stderr)
    numbers["wall_seconds"] = time.perf_counter() - started
    if args.json:
        E.write_json(numbers, args.json)
        print(f"wrote {args.json}")
    if args.png:
        if args.suite:
            E.plot_suite(result, args.png)
        else:
            E.plot_recordings(numbers, args.png)
        print(f"wrote {args.png}")
    return 0


class _HelpFormatter(argparse.HelpFormatter):
    """Every option's default in its help, unless the help already says it or there is none to say (no default, a
    switch, an empty list)."""

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        if (re.search(r"\bdefault\b(?!_)", text) or not action.option_strings or default is None or default is False
                or default == argparse.SUPPRESS or default == []):
            return text
        shown = ",".join(map(_default_text, default)) if isinstance(default, (tuple, list)) else _default_text(default)
        return f"{text} (default: {shown.replace('%', '%%')})"


def _default_text(value) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _show_defaults(parser: argparse.ArgumentParser) -> None:
    """_HelpFormatter for `parser` and every subcommand under it, also those added later by a one-line edit."""
    parser.formatter_class = _HelpFormatter
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                _show_defaults(child)


def _version_text() -> str:
    from host import __version__
    from host.protocol_messages import PROTOCOL_VERSION

    return f"host {__version__} (serial protocol {PROTOCOL_VERSION})"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="host", description="Model-less active compliance for tendon-driven continuum robots")
    parser.add_argument("--version", action="version", version=_version_text(),
                        help="print the package's version and the serial protocol's, and exit")
    sub = parser.add_subparsers(dest="command", required=True)

    def plant_arg(p, what="the robot"):
        p.add_argument("--plant", metavar="MODULE:CLASS", help=f"{what}: any host.plant.Plant, as package.module:Class "
                       "or the name of an installed tendon_compliance.plants entry point, made as Class(seed=...) "
                       "(default: the built-in simulator)")

    def robot_config_arg(p):
        p.add_argument("--robot-config", metavar="FILE", help="TOML file overriding simulator parameters (see host/sim/robot.toml)")

    def motion_args(p):  # the board's motion settings (set_params): home per cable, travel, speed limit
        p.add_argument("--home", type=_home, metavar="A,B,C", help="home take-up in mm per cable (one value: all "
                       "three), the pose idle holds and the servos start at; default: SITL's own, else the board's")
        p.add_argument("--travel", type=_travel, default=DEFAULT_TRAVEL, metavar="MIN,MAX",
                       help="the travel every command is kept in, mm (default 0,60)")
        p.add_argument("--speed", type=_positive(float), default=DEFAULT_SPEED, metavar="MM_S",
                       help="speed limit of the compliant controller and of idle's move home, mm/s (default 20; "
                            "idle moves home at 2 mm/s at most)")

    def baud_arg(p):  # beside every --port: the line rate a USB-serial adapter or the ST-LINK's COM port is set to
        from host.protocol_messages import LINK_BAUD

        p.add_argument("--baud", type=_positive(int), default=LINK_BAUD,
                       help=f"serial line rate (default {LINK_BAUD}, the board images'; a pty or socket ignores it)")

    sim = sub.add_parser("sim", help="the built-in simulated robot").add_subparsers(dest="sim_command", required=True)
    sweep = sim.add_parser("sweep", help="paper Fig. 2: tension during linear cable motion at several speeds")
    sweep.add_argument("--out", required=True, help="output directory for sweep.png, sweep.csv, sweep.json")
    sweep.add_argument("--speeds", type=_speeds, default=(1.0, 2.5, 10.0), help="cable speeds in mm/s (default 1,2.5,10)")
    sweep.add_argument("--amplitude", type=_positive(float), default=6.0, help="stroke of the pulled cable in mm")
    sweep.add_argument("--seed", type=int, default=0, help="the simulated robot's seed")
    sweep.add_argument("--sensor", choices=("fast", "exact"), default="fast",
                       help="sensor chain: per-sample at 20 kHz (exact) or its per-tick equivalent (fast)")
    robot_config_arg(sweep)
    plant_arg(sweep)
    sweep.set_defaults(func=cmd_sim_sweep)
    params = sim.add_parser("params", help="list every simulator parameter with its unit and source")
    robot_config_arg(params)
    params.set_defaults(func=cmd_sim_params)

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

    tr = sub.add_parser("train", help="train a tension predictor on a recording")
    tr.add_argument("--data", required=True, help="recording directory")
    tr.add_argument("--arch", choices=("lstm", "gru", "cnn", "mlp", "window-mlp"), default="lstm",
                    help="model architecture; the firmware runs lstm")
    tr.add_argument("--hidden", type=_positive(int), default=64, help="LSTM/GRU units, or CNN kernel size")
    tr.add_argument("--seq", type=_positive(int), default=200, help="TBPTT chunk / window length in ticks")
    tr.add_argument("--epochs", type=_positive(int), default=120, help="passes over the training block")
    tr.add_argument("--batch", type=_positive(int), default=16, help="parallel streams")
    tr.add_argument("--optimizer", choices=("adam", "sgd"), default="adam",
                    help="adam (default: lr 3e-3, cosine decay) or the paper's sgd (momentum 0.9, lr 0.005)")
    tr.add_argument("--lr", type=_positive(float), default=None,
                    help="learning rate (default: 3e-3 with adam, 0.005 with sgd)")
    tr.add_argument("--seed", type=int, default=0, help="seed of the initial weights and of the training streams")
    tr.add_argument("--threads", type=int, default=0, help="torch threads; 0: torch's own choice")
    tr.add_argument("--ema", type=float, default=None, help="keep an exponential moving average of the weights with "
                    "this decay per update and save it; 0: off (default 0.999 with adam, off with sgd)")
    tr.add_argument("--deadband", choices=("rest", "paper"), default="rest",
                    help="lambda per cable: rest (default: the 99.9 %% quantile of the error while standing still, "
                         "power-on included) or paper (1.25 x the validation MAE, Sec. IV)")
    tr.add_argument("--state-noise", type=float, default=0.05, metavar="S",
                    help="relative noise on the carried LSTM state at each chunk boundary, so the model forgets a "
                         "perturbation rather than carrying it (default %(default)s)")
    tr.add_argument("--independent", action="append", default=[], metavar="REC",
                    help="another recording of the same robot (e.g. another seed), scored whole beside the "
                         "validation block; repeatable")
    tr.add_argument("--resume", action="store_true", help="continue the unfinished run checkpointed in OUT.ckpt")
    tr.add_argument("--overwrite", action="store_true", help="replace an existing model file OUT.pt (and start "
                    "afresh over an unfinished run's OUT.ckpt)")
    tr.add_argument("--out", required=True, help="model file, e.g. models/lstm64 (.pt is added unless the name "
                    "ends in it)")
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    tr.set_defaults(func=cmd_train)

    cmp_ = sub.add_parser("compare", help="the paper's Table I on a recording, with baselines and the noise floor")
    cmp_.add_argument("--data", required=True, help="recording directory")
    cmp_.add_argument("--json", required=True, metavar="PATH", help="results as JSON (a bar chart .png beside it)")
    cmp_.add_argument("--epochs-scale", type=_positive(float), default=1.0, help="scale every row's epochs")
    cmp_.add_argument("--only", nargs="*", metavar="ROW", help="train only these rows, each matched whole: a "
                      "label ('LSTM-64 (seq 200)'), a name ('LSTM-64': both seqs) or an architecture ('mlp', "
                      "'window-mlp'); default: every row")
    cmp_.add_argument("--seed", type=int, default=0, help="training seed of every row")
    cmp_.add_argument("--threads", type=int, default=1, help="torch threads; 0: torch's own choice")
    cmp_.add_argument("--quiet", action="store_true", help="no progress bars")
    cmp_.set_defaults(func=cmd_compare)

    plot = sub.add_parser("plot", help="figures").add_subparsers(dest="plot_command", required=True)
    pp = plot.add_parser("predictions", help="recorded and predicted tension over time (paper Fig. 3)")
    pp.add_argument("model", help="a model file (.pt, from host train)")
    pp.add_argument("recording", help="recording directory; its validation block is plotted")
    pp.add_argument("--out", required=True, help="PNG path (numbers go to the .json beside it)")
    pp.add_argument("--seconds", type=_positive(float), default=60.0, help="span to plot, in seconds")
    pp.add_argument("--start", type=float, default=0.0, help="seconds into the validation block")
    pp.set_defaults(func=cmd_plot_predictions)

    ex = sub.add_parser("export-onnx", help="export the float model to ONNX and check it against PyTorch")
    ex.add_argument("model", help="a model file (.pt, from host train)")
    ex.add_argument("--out", required=True, help="the .onnx file to write")
    ex.add_argument("--data", help="recording whose validation block is used for the parity check")
    ex.add_argument("--check-ticks", type=_positive(int), default=2000, help="validation ticks the parity check "
                    "runs over")
    ex.set_defaults(func=cmd_export_onnx)

    st = sub.add_parser("sitl", help="run the firmware natively against the simulator; serial protocol on a pty")
    st.add_argument("--rate", type=_control_rate, default=100, help="control rate in Hz, dividing 20000")
    st.add_argument("--seed", type=int, default=0, help="the simulated robot's seed")
    st.add_argument("--flash", help="file that keeps the firmware's flash (weights, parameters) across runs")
    st.add_argument("--seconds", type=_positive(float), help="stop after this much robot time")
    robot_config_arg(st)
    st.set_defaults(func=cmd_sitl)

    qm = sub.add_parser("qemu", help="run the STM32F405 image under qemu-system-arm against the simulator; "
                        "protocol on a socket:// URL")
    qm.add_argument("--rate", type=_control_rate, default=100, help="control rate in Hz, dividing 20000")
    qm.add_argument("--seed", type=int, default=0, help="the simulated robot's seed")
    qm.add_argument("--seconds", type=_positive(float), help="stop after this much robot time")
    robot_config_arg(qm)
    qm.set_defaults(func=cmd_qemu)

    xb = sub.add_parser("xbuild", help="cross-build the STM32 envs of platformio.ini with arm-none-eabi-gcc; sizes")
    xb.add_argument("--env", action="append", help="env to build (repeatable; default: all STM32 envs)")
    xb.add_argument("--json", metavar="PATH", help="also write the sizes to PATH")
    xb.set_defaults(func=cmd_xbuild)

    fl = sub.add_parser("flash", help="compile a model's weights into a board image and `pio run -t upload` it")
    fl.add_argument("model", help="a trained .pt model (host train)")
    fl.add_argument("--env", required=True, help="nucleo_f446re or adafruit_feather_f405")
    fl.add_argument("--data", help="recording to calibrate the fixed-point ranges on (default: the model's own)")
    fl.add_argument("--no-upload", action="store_true", help="build the image only")
    fl.set_defaults(func=cmd_flash)

    fz = sub.add_parser("fuzz", help="libFuzzer (ASan, UBSan) on the firmware's frame parser and command handler")
    fz.add_argument("--runs", type=_positive(int), help="stop after this many executions")
    fz.add_argument("--seconds", type=_positive(int), help="stop after this much time")
    fz.add_argument("--corpus", help="corpus directory (default firmware/fuzz/corpus)")
    fz.add_argument("--keep-corpus", action="store_true", help="read the corpus but add nothing to it")
    fz.set_defaults(func=cmd_fuzz)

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
    dr.add_argument("--cycle-hz", type=_positive(float), default=168e6, metavar="HZ",
                    help="what telemetry's loop_cycles counts per second: the STM32 core clock (default 168e6); "
                         "1e9 for the native build, which counts ns")
    dr.add_argument("--clear-fault", action="store_true",
                    help="clear a latched fault first (once its cause is fixed); the checks show whether it returns")
    dr.set_defaults(func=cmd_doctor)

    def gauge_port_args(p):
        p.add_argument("--port", required=True, help="serial port, socket:// URL, or 'sitl': a private SITL whose "
                       "simulated bench unhooks and loads the cables itself (its robot from --robot-config)")
        baud_arg(p)
        p.add_argument("--rail-low", type=_at_least(0), metavar="COUNTS", help="low railed threshold of every cable: "
                       "a raw reading below it for 10 ms in collect or compliant mode latches the sensor fault; 0 "
                       "switches it off (default: half of each cable's zero reading)")
        p.add_argument("--save", action="store_true", help="store the result in the board's flash (idle or fault "
                       "mode); the board's motion settings stay")
        p.add_argument("--json", metavar="PATH", help="also write the numbers to PATH")
        robot_config_arg(p)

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
    exp.set_defaults(func=cmd_experiment)

    ew = sub.add_parser("export-weights", help="quantize a trained LSTM for the firmware: weight blob + C++ header")
    ew.add_argument("model", help="a trained LSTM model file (.pt, from host train)")
    where = ew.add_mutually_exclusive_group()
    # outside the tracked tree by default: a trial export must not change the firmware's compiled-in model
    where.add_argument("--out", default=str(Path("out") / "weights"),
                       help="directory for weights.bin, default_weights.h, weights.json")
    where.add_argument("--firmware", action="store_true", help="write into the checkout's firmware/weights/ "
                       "instead: the tracked, compiled-in default weights (regenerate them on purpose only)")
    ew.add_argument("--data", help="recording to calibrate on and to measure the quantization cost with")
    ew.add_argument("--region-from", metavar="REC", help="recording whose commands bound the region the firmware's "
                    "controller stays in (default: the model file's own region; without one, unbounded)")
    ew.add_argument("--no-eval", action="store_true", help="skip measuring the quantization cost")
    ew.add_argument("--deadband", choices=("model", "paper"), default="model",
                    help="lambda in the blob: the model file's own (default; host train --deadband chose it) or the "
                         "paper's 1.25 x validation MAE per cable")
    ew.set_defaults(func=cmd_export_weights)

    ev = sub.add_parser("evaluate", help="score a model on recordings (independent ones whole), or on a built-in "
                        "suite of open-loop scenarios on the simulator")
    ev.add_argument("model", help="a model file (.pt, from host train)")
    ev.add_argument("recordings", nargs="*", metavar="REC", help="recordings to score on (not with --suite)")
    ev.add_argument("--suite", action="store_true", help="Fig. 2 ramps, steps, chirps, common-mode and two-cable "
                    "moves, rests, inside the model's training region, on the simulated robot")
    ev.add_argument("--seeds", type=_positive(int), default=3, help="robot seeds for --suite (default 3)")
    ev.add_argument("--json", metavar="PATH", help="also write the numbers to PATH")
    ev.add_argument("--png", metavar="PATH", help="also draw the ratios to the validation MAE and the worst case")
    robot_config_arg(ev)
    plant_arg(ev, "the robot --suite runs on")
    ev.set_defaults(func=cmd_evaluate)

    data = sub.add_parser("data", help="inspect recordings").add_subparsers(dest="data_command", required=True)
    info = data.add_parser("info", help="summarise a recording: duration, ranges, band violations, parts, damage")
    info.add_argument("recording", help="recording directory")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")
    info.set_defaults(func=cmd_data_info)

    bench = sub.add_parser("bench", help="benchmarks (tables, optional JSON)").add_subparsers(dest="bench_command", required=True)
    bsim = bench.add_parser("sim", help="simulator speed: 100 Hz data with the sensor chain, vs real time")
    bsim.add_argument("--json", metavar="PATH", help="also write the numbers to PATH")
    bsim.add_argument("--hours", type=_positive(float), default=1.0, help="robot hours per repeat (default 1)")
    bsim.add_argument("--repeat", type=_positive(int), default=3, help="repeats; the median is reported")
    bsim.add_argument("--seed", type=int, default=0, help="the simulated robot's seed")
    robot_config_arg(bsim)
    bsim.set_defaults(func=cmd_bench_sim)
    bcol = bench.add_parser("collect", help="collection speed: hours of simulated recording, wall time")
    bcol.add_argument("--json", metavar="PATH", help="also write the numbers to PATH")
    bcol.add_argument("--hours", type=_positive(float), default=6.0, help="robot hours to record (default 6)")
    bcol.add_argument("--repeat", type=_positive(int), default=1, help="repeats; the median is reported")
    robot_config_arg(bcol)
    bcol.set_defaults(func=cmd_bench_collect)
    bfw = bench.add_parser("firmware", help="instructions per 20 kHz sample and per control tick on a Cortex-M4, "
                           "image sizes")
    bfw.add_argument("--json", metavar="PATH", help="also write the numbers to PATH")
    bfw.set_defaults(func=cmd_bench_firmware)
    bsk = bench.add_parser("soak", help="SITL for hours of robot time with telemetry every tick: frames lost, "
                           "memory growth")
    bsk.add_argument("--hours", type=_positive(float), default=1.0, help="robot hours to run")
    bsk.add_argument("--rate", type=int, default=1000, help="control and telemetry rate in Hz")
    bsk.add_argument("--seed", type=int, default=0, help="the simulated robot's seed")
    bsk.add_argument("--json", metavar="PATH", help="also write the numbers to PATH")
    bsk.set_defaults(func=cmd_bench_soak)
    brs = bench.add_parser("rest", help="compliant from power-on with nothing touching: how far each cable walks "
                           "(criterion: 0.5 mm, no travel limit)")
    brs.add_argument("--weights", help="weights.bin to store in the firmware (default: its compiled-in model)")
    brs.add_argument("--model", help="a .pt model file, exported and stored in the firmware")
    brs.add_argument("--case", action="append", metavar="NAME:ROBOT_TOML:WEIGHTS",
                     help="a robot and its weights (.bin or .pt); either path may be empty for the default; repeatable")
    brs.add_argument("--minutes", type=_positive(float), default=10.0, help="robot time per seed (default 10)")
    brs.add_argument("--seeds", type=_positive(int), default=6, help="seeds 0..N-1 per case (default 6)")
    brs.add_argument("--rate", type=int, default=100, help="control rate in Hz (default 100)")
    brs.add_argument("--jobs", type=_positive(int), default=1, help="SITL runs at a time, one process and about "
                     "one core each (default 1)")
    brs.add_argument("--json", metavar="PATH", help="also write the numbers to PATH")
    robot_config_arg(brs)
    brs.set_defaults(func=cmd_bench_rest)
    btr = bench.add_parser("train", help="LSTM-64 training: time to reach 1.05x a long run's validation error")
    btr.add_argument("--data", required=True, help="recording (the 6 h one for the headline number)")
    btr.add_argument("--reference", required=True, help="model file of the long run (>= 1 h) of the same model")
    btr.add_argument("--epochs", type=_positive(int), default=120, help="epochs of the candidate run")
    btr.add_argument("--candidate", help="an already trained default-recipe model file instead of training one")
    btr.add_argument("--threads", type=int, default=0, help="torch threads; 0: torch's own choice")
    btr.add_argument("--json", metavar="PATH", help="also write the numbers to PATH")
    btr.set_defaults(func=cmd_bench_train)
    _show_defaults(parser)
    return parser


def _user_errors() -> tuple[type, ...]:
    """The library's exceptions that mean bad input. Only those of modules already imported: a DataError can come
    only from host.train once a command has loaded it, so main needs no torch (and no pint) of its own."""
    kinds = [UserError]
    for module, name in (("host.sim.config", "ConfigError"), ("host.train", "DataError")):
        if module in sys.modules:
            kinds.append(getattr(sys.modules[module], name))
    return tuple(kinds)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("host: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader of our output went away (`host ... | head`): not an error of ours
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except Exception as exc:
        from host._extras import command_words, explain

        missing = explain(exc)  # an extra not installed, or no firmware sources here: which, in one line
        if missing is not None:
            command = command_words(parser, sys.argv[1:] if argv is None else argv)
            print(f"host: error: {missing.said_for(command)}", file=sys.stderr)
            return EXIT_USAGE
        if not isinstance(exc, _user_errors()):
            raise
        print(f"host: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
