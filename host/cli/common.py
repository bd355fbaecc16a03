"""What every `host` command shares: argument types, output checks, plant and port helpers, one-line errors."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from pathlib import Path

from host.limits import SAMPLE_RATE_HZ
from host.protocol.commands import DEFAULT_SPEED_MM_S, DEFAULT_TRAVEL_MM


EXIT_USAGE = 2


class UserError(Exception):
    """A problem with what the user asked for; printed as one line."""


# directories _writable_dir made for this command's outputs, deepest last: host.cli.main removes those still empty
# when the command fails, so a command refused after its output checks leaves nothing behind
MADE_FOR_OUTPUT: list[Path] = []


def remove_empty_output_dirs() -> None:
    """Removes the still-empty directories this command made for its outputs (MADE_FOR_OUTPUT), deepest first."""
    while MADE_FOR_OUTPUT:
        try:
            MADE_FOR_OUTPUT.pop().rmdir()
        except OSError:  # it holds something (a partial result worth keeping) or is gone: leave the rest too
            MADE_FOR_OUTPUT.clear()


def _missing_dirs(path: Path) -> list[Path]:
    """The directories of `path` that do not exist yet, the deepest first: what making it would create."""
    missing, here = [], path.absolute()
    while not here.exists() and here != here.parent:
        missing.append(here)
        here = here.parent
    return missing


def _writable_dir(path: Path) -> Path:
    missing = _missing_dirs(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        MADE_FOR_OUTPUT.extend(reversed(missing))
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
    missing = _missing_dirs(path)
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


def _new_file(path: Path, flag: str, overwrite: bool, recording: Path | None = None) -> Path:
    """An output file a command is about to write: refused if it is a directory, lies inside the recording being
    read (it could replace the recording's own data), or exists without --overwrite. Creates nothing: callers make
    its directory once their inputs have opened, so a refused command leaves nothing behind."""
    if recording is not None and path.absolute().resolve().is_relative_to(Path(recording).absolute().resolve()):
        raise UserError(f"{flag} '{path}' lies inside the recording '{recording}': write it elsewhere")
    if path.is_dir():
        raise UserError(f"{flag} '{path}' is a directory; give a file name")
    if path.exists() and not overwrite:
        raise UserError(f"'{path}' exists; give --overwrite to replace it")
    return path


def _tcp_port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a port number") from None
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"a TCP port is 1 to 65535, not {port}")
    return port


def open_view(*args, web_port: int | None = None, **kwargs):
    """A rerun View (host.interop.rerun_view), where a web port already taken is one line, not a traceback."""
    from host.interop.rerun_view import View

    try:
        return View(*args, web_port=web_port, **kwargs)
    except RuntimeError as exc:  # rerun's servers: "Failed to create server: Address already in use (os error 98)"
        where = f"--web-port {web_port}: " if web_port else ""
        raise UserError(f"{where}the viewer could not start: {(str(exc).splitlines() or [''])[0]}") from None


def _report(result: dict, json_path: str | None, table=None) -> None:
    """A benchmark's result: its table (host.bench.print_table) unless the command printed its own, then its numbers
    in json_path when one was given."""
    from host.bench import print_table, write_json

    if table is not None:
        print_table(result, table)
    if json_path:
        write_json(result, json_path)
        print(f"wrote {json_path}")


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


def bounded(kind, low=None, high=None, *, above: bool = False, below: bool = False):
    """An argparse type: a number of `kind` (int or float) within [low, high] (low excluded when `above`, high when
    `below`), finite. Every numeric option is one of these (tests/test_arguments.py walks the parser), so that each
    kind of value is checked once, with one wording."""
    whole = kind is int

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number, not '{text}'" if whole
                                             else f"'{text}' is not a number") from None
        if value != value:  # nan
            raise argparse.ArgumentTypeError(f"'{text}' is not a number")
        if value in (float("inf"), float("-inf")):  # inf would train on, into nan, or overflow a count
            raise argparse.ArgumentTypeError(f"must be finite, not {text}")
        if low is not None and (value <= low if above else value < low):
            raise argparse.ArgumentTypeError(("must be positive" if above and low == 0 else
                                              f"must be {'above' if above else 'at least'} {low:g}") + f", not {text}")
        if high is not None and (value >= high if below else value > high):
            raise argparse.ArgumentTypeError(f"must be {'below' if below else 'at most'} {high:g}, not {text}")
        return value

    return parse


def _positive(kind):
    return bounded(kind, 0, above=True)


def _at_least(minimum, kind=int):
    return bounded(kind, minimum)


# seeds go to numpy's SeedSequence, which takes non-negative integers; 32 bits is what every seed here needs
SEED = bounded(int, 0, 2 ** 32 - 1)
# robot time to record or run: positive, and at most about a year, so that a count of ticks stays an integer
HOURS = bounded(float, 0, 10_000.0, above=True)
MINUTES = bounded(float, 0, 600_000.0, above=True)
THREADS = bounded(int, 0, 4096)  # torch threads; 0: torch's own choice
DECAY = bounded(float, 0, 1, below=True)  # an exponential average's decay per update; 0: off
RELATIVE_NOISE = bounded(float, 0, 1)  # noise relative to a signal's own size
REST_MINUTES = bounded(float, 0, 600.0)  # a rest check after the experiments; 0: none
OFFSET_SECONDS = bounded(float, 0)  # where a span starts, in seconds from a block's start


def _numbers(text: str, what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what}, not '{text}'") from None
    if not all(abs(v) < float("inf") for v in values):  # also refuses nan
        raise argparse.ArgumentTypeError(f"{what}, not '{text}'")
    return values


class AllCables(tuple):
    """One value given for every cable: three copies (the single segment's), and for_cables repeats it for any count."""

    def __new__(cls, value: float):
        return super().__new__(cls, (value,) * 3)


def for_cables(values, cables: int, option: str):
    """A per-cable option's values for a robot or board of `cables`: one value repeated, or exactly one per cable
    (UserError otherwise); None stays None."""
    if values is None:
        return None
    if isinstance(values, AllCables):
        return (values[0],) * int(cables)
    if len(values) != int(cables):
        raise UserError(f"{option} gives {len(values)} values; this robot has {cables} cables: give one per cable, "
                        "or one for all")
    return tuple(values)


def _each(values):
    """A per-cable option for library code: one value given for all as a single value (the library repeats it for
    the robot's cables), else the values as given; None stays None."""
    return values[:1] if isinstance(values, AllCables) else values


def _per_cable(text: str, not_numbers: str, wrong_shape: str, positive: bool = False) -> tuple:
    """A,B,C,..., one value per cable (up to twelve), or one value for all (AllCables); `positive` refuses zero and
    below."""
    values = _numbers(text, not_numbers)
    if not 1 <= len(values) <= 12 or (positive and not all(v > 0 for v in values)):
        raise argparse.ArgumentTypeError(f"{wrong_shape}, not '{text}'")
    return AllCables(values[0]) if len(values) == 1 else values


def _home(text: str) -> tuple:
    """--home A,B,C: the take-up in mm of each cable (one value: the same for all)."""
    return _per_cable(text, "home must be A,B,C (mm per cable) or one take-up in mm for all",
                      "home must be A,B,C (mm per cable) or one take-up for all")


def _deadband(text: str) -> tuple:
    """--lambda A,B,C: a deadband in N per cable (one value: all), each positive."""
    return _per_cable(text, "lambda must be A,B,C (N per cable) or one value for all",
                      "lambda must be A,B,C or one value, positive newtons", positive=True)


def _travel(text: str) -> tuple[float, float]:
    values = _numbers(text, "travel must be MIN,MAX in mm")
    if len(values) != 2:
        raise argparse.ArgumentTypeError(f"travel must be MIN,MAX in mm, not '{text}'")
    return values


def _motion(args):
    """(home or None, travel, speed) of --home, --travel, --speed, checked together: one line if they make no sense."""
    from host.protocol.commands import check_motion

    try:
        check_motion(args.home, args.travel, args.speed)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    return args.home, args.travel, args.speed


def _motion_given(args) -> bool:
    return args.home is not None or args.travel != DEFAULT_TRAVEL or args.speed != DEFAULT_SPEED


DEFAULT_TRAVEL = DEFAULT_TRAVEL_MM  # mm, params_message's (host/limits.py)


DEFAULT_SPEED = DEFAULT_SPEED_MM_S  # mm/s


def _control_rate(text: str) -> int:
    """--rate of the firmware's control loop: a whole number of Hz dividing the sample rate (host/limits.py)."""
    try:
        rate = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number of Hz, not '{text}'") from None
    if rate < 1 or SAMPLE_RATE_HZ % rate:
        raise argparse.ArgumentTypeError(f"must divide {SAMPLE_RATE_HZ} Hz (e.g. 100, 500, 1000), not {text}")
    return rate


def _band(text: str):
    from host.data.surface import BandError, TensionBand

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


def _make_plant(named, seed: int, rate_hz: float | None = None):
    from host.plant import PlantSpecError, make_plant

    try:
        return make_plant(named, seed, rate_hz)
    except PlantSpecError as exc:
        raise UserError(str(exc)) from None
    except Exception as exc:  # noqa: BLE001 - whatever a third-party plant raises while it starts, one line
        raise UserError(f"--plant: the plant could not be made: {type(exc).__name__}: {exc}") from None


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
        from host.board.serial_plant import serial_plant_factory

        _check_port(args.port)
        home, travel, speed = _motion(args)
        home = _each(home)  # one take-up: for each of the board's cables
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
    if port == "sitl":
        return
    if "://" in port:
        scheme, _, rest = port.partition("://")
        if scheme in ("socket", "rfc2217"):  # pyserial's own word for a bad TCP port is its option list
            host, _, tcp = rest.split("?")[0].rpartition(":")
            if not host or not tcp.isdigit() or not 1 <= int(tcp) <= 65535:
                raise UserError(f"--port '{port}': write it as {scheme}://HOST:PORT with a TCP port from 1 to 65535")
        return
    looks_like_path = ("/" in port or "\\" in port) and not port.startswith("\\\\.\\")  # \\.\COM10: a device
    if looks_like_path and not os.path.exists(port):
        raise UserError(f"--port '{port}' does not exist (give a serial device, a pyserial URL such as "
                        "socket://HOST:PORT, or 'sitl')")


def _baud(args) -> int:
    """--baud, else the board images' line rate (firmware/protocol/messages.toml link_baud)."""
    from host.protocol.messages import LINK_BAUD

    return getattr(args, "baud", None) or LINK_BAUD


@contextlib.contextmanager
def _connected(port: str, baud: int | None = None, config=None, scenario=None, calibrate: bool = True):
    """(Link, Sitl or None) for --port at `baud` (default: the boards' rate), handshaken; 'sitl' starts the
    software-in-the-loop firmware for this command (its robot from `config`, what happens to it from `scenario`;
    calibrate: its gauges from the plant's calibration first, else a new board's). Link failures inside the block
    become one-line errors; both are closed on the way out."""
    from host.protocol import messages as pm
    from host.protocol.link import Link, LinkError, slot_report
    from host.board.serial_plant import open_port
    from host.fixedpoint.blob import BlobError
    from host.firmware.sitl import SitlError

    _check_port(port)
    try:
        name, sitl = open_port(port, config=config, scenario=scenario, calibrate=calibrate)
    except SitlError as exc:
        raise UserError(str(exc)) from None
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


def _relative(path: Path) -> str:
    from host.firmware.pio import ROOT

    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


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
    from host.fixedpoint.blob import MAGIC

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


def _load_model_for(model_path, rec_path, other_robot: bool = False):
    from host.learn.train import check_same_robot, load_dataset, load_model

    _model_file(model_path)
    model, file = load_model(model_path)
    data = load_dataset(rec_path) if rec_path else None
    if data is not None:
        _other_robot_notes([check_same_robot(file, data, other_robot)])
    return model, file, data


def _blob_bytes(path: Path, warn=_warn) -> bytes:
    """The bytes of a weight blob: weights.bin as it is, or a .pt model file exported first (formats from its stored
    calibration)."""
    import tempfile

    if path.suffix != ".pt":
        return path.read_bytes()
    from host.fixedpoint.export import export

    with tempfile.TemporaryDirectory() as tmp:
        export(path, tmp, evaluate=False, warn=warn)
        return (Path(tmp) / "weights.bin").read_bytes()


def _read_blob(weights: str, warn=None) -> bytes:
    """A weight blob from weights.bin, or exported from a .pt model file; checked, one line if it is bad."""
    from host.fixedpoint.blob import BlobError, check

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
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise UserError(text if weights in text else f"'{weights}': {text}") from None  # the file named once
    return blob


def plant_arg(p, what="the robot"):
    p.add_argument("--plant", metavar="MODULE:CLASS", help=f"{what}: any host.plant.Plant, as package.module:Class "
                   "or the name of an installed tendon_compliance.plants entry point, made as Class(seed=...) (and "
                   "rate_hz=... where a command runs at a control rate) "
                   "(default: the built-in simulator)")


def other_robot_arg(p):
    """The one rule where a model meets a robot (host.learn.train.check_robot_identity): refused when the two are
    known to differ, unless this flag asks for it; then a note says how they differ."""
    p.add_argument("--other-robot", action="store_true", help="use the model on a robot other than the one it was "
                   "trained on (refused otherwise): for generalisation studies; a note says how the robots differ")


def _other_robot_notes(differences, what: str = "") -> None:
    """One stderr note per model-robot difference that --other-robot let through."""
    for difference in differences:
        if difference:
            print(f"note: {what}{difference}; used there as --other-robot asks", file=sys.stderr)


def _weights_meet_robot(blob: bytes | None, robot_config: str | None, named=None, rate_hz: float | None = None,
                        other_robot: bool = False, what: str = "") -> None:
    """The rule of other_robot_arg for a weight blob (None: the firmware's compiled-in one) that SITL will run on
    the simulator of robot_config (a TOML path; None: the default robot), or on the plant `named` when given."""
    from host.fixedpoint.blob import check
    from host.learn.train import DataError, check_blob_robot
    from host.plant import plant_identity

    if named is not None:
        robot = _make_plant(named, 0, rate_hz)
        try:
            identity, cables = plant_identity(robot.describe()), len(robot.home_cables())
        finally:
            robot.close()
    else:
        from host.sim import SimulatedRobot
        from host.sim.config import load_config

        simulated = SimulatedRobot(load_config(robot_config))
        identity, cables = plant_identity(simulated.describe()), simulated.cables
    if blob is None:  # the compiled-in model of the robot's build (platformio.ini): its weights.bin is the source
        from host.fixedpoint.export import BLOB_NAME
        from host.firmware.pio import compiled_weights_dir, env_for

        try:
            env_for("native", cables)
        except ValueError as exc:
            raise UserError(f"{what}{exc}") from None
        path = compiled_weights_dir(cables) / BLOB_NAME
        if not path.is_file():
            return  # an installed package: which robot the compiled-in model learned is not known here
        blob = path.read_bytes()
    if check(blob).cables != cables:
        raise UserError(f"{what}the weights drive {check(blob).cables} cables, the robot has {cables}")
    try:
        difference = check_blob_robot(check(blob).robot_id, identity, other_robot)
    except DataError as exc:
        raise UserError(f"{what}{exc}") from None
    _other_robot_notes([difference], what)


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
    from host.protocol.messages import LINK_BAUD

    p.add_argument("--baud", type=_positive(int), default=LINK_BAUD,
                   help=f"serial line rate (default {LINK_BAUD}, the board images'; a pty or socket ignores it)")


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
