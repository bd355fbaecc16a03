"""The live view in rerun (host monitor --view, host data view): what it logs, read back through rerun's own reader, and
the served web viewer as a person sees it, screenshotted in headless Chromium."""

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from host.cli import main
from host.firmware.sitl import Scenario

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = os.environ.get("CHROMIUM", "/usr/bin/chromium")
# what headless Chromium needs here: no sandbox as root, no GPU (WebGL then runs on SwiftShader), nothing from outside
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


def rerun_or_skip():
    return pytest.importorskip("rerun", reason="the 'view' extra (rerun-sdk) is not installed")


def read_rrd(path: Path) -> dict:
    """entity path -> (static chunks' record batches, temporal pyarrow Table), through rerun's RrdReader."""
    import pyarrow as pa

    from rerun.chunk import RrdReader

    static, temporal = {}, {}
    for chunk in RrdReader(path).stream().to_chunks():
        side = static if chunk.is_static else temporal
        side.setdefault(chunk.entity_path, []).append(pa.Table.from_batches([chunk.to_record_batch()]))
    out = {}
    for entity in set(static) | set(temporal):
        tables = temporal.get(entity, [])
        table = pa.concat_tables(tables, promote_options="default") if tables else None
        if table is not None and "time" in table.column_names:
            table = table.sort_by("time")
        out[entity] = (static.get(entity, []), table)
    return out


def scalars(table) -> np.ndarray:
    return table.column("Scalars:scalars").combine_chunks().flatten().to_numpy()


def seconds(table, name="time") -> np.ndarray:
    return table.column(name).cast("int64").to_numpy() / 1e9


CABLE_SERIES = [f"/cable/{c}/{s}" for c in "ABC" for s in ("force/tension", "force/F_int", "external/F_ext",
                                                           "command/command")]


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A minute of the simulator collected as `host collect` does: 40 s at rest after power-on, then motion."""
    from host.data.collect import collect
    from host.data.recording import open_recording
    from host.data.surface import TensionBand
    from host.sim import SimulatedRobot, load_config

    root = tmp_path_factory.mktemp("view") / "rec"
    cfg = load_config()
    collect(root, lambda seed, run: SimulatedRobot(cfg, seed=seed), 60.0, TensionBand(5.0, 40.0), progress=False)
    return open_recording(root)


def test_host_and_its_other_commands_never_import_rerun(recording):
    code = ("import sys\nfrom host.cli import main\nimport host.interop.rerun_view\n"
            f"assert main(['data', 'info', {str(recording.root)!r}]) == 0\n"
            "loaded = sorted(m for m in sys.modules if m.split('.')[0] in ('rerun', 'rerun_bindings'))\n"
            "assert not loaded, loaded[:5]\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert run.returncode == 0, run.stderr


def test_without_the_extra_the_view_says_so_in_one_line(recording):
    code = ("import sys\nsys.modules['rerun'] = None  # as if rerun-sdk were not installed\n"
            "from host.cli import main\n"
            f"sys.exit(main(['data', 'view', {str(recording.root)!r}]))\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "host data view needs the 'view' extra" in lines[0] and "pip install" in lines[0], \
        run.stderr


def test_a_recording_reads_back_whole_through_rerun(recording, tmp_path, capsys):
    rerun_or_skip()
    out = tmp_path / "rec.rrd"
    assert main(["data", "view", str(recording.root), "--rrd", str(out), "--lambda", "0.4,0.5,0.6"]) == 0
    logged = read_rrd(out)
    table = recording.table()
    t = table.column("t").to_numpy()
    for i, c in enumerate("ABC"):
        for path, column in (("force/tension", "tension"), ("force/F_int", "tension_internal"),
                             ("external/F_ext", "tension_external"), ("command/command", "command"),
                             ("command/cable", "cable")):
            static, series = logged[f"/cable/{c}/{path}"]
            assert static, f"{c}/{path} has no style"
            assert series.num_rows == table.num_rows, f"{c}/{path}"
            np.testing.assert_allclose(seconds(series), t, atol=1e-9)
            np.testing.assert_array_equal(scalars(series), table.column(f"{column}_{i + 1}").to_numpy().astype(float))
        for path, sign in (("external/deadband_low", -1), ("external/deadband_high", 1)):
            np.testing.assert_allclose(scalars(logged[f"/cable/{c}/{path}"][1]), sign * (0.4, 0.5, 0.6)[i])
    texts = logged["/events"][1].column("TextLog:text").to_pylist()
    texts = [x[0] if isinstance(x, list) else x for x in texts]
    assert "run 0 started" in texts
    assert [x for x in texts if x.startswith("segment ")] == [f"segment {s['segment']}: {s['kind']}"
                                                               for s in recording.segments]
    states = logged["/status/mode"][1].column("StateChange:state").to_pylist()
    sleeping = table.column("sleeping").to_numpy(zero_copy_only=False)
    assert len(states) == 1 + int(np.count_nonzero(sleeping[1:] != sleeping[:-1]))
    assert "robot/backbone" not in logged  # a recording holds no shape
    assert str(out) in capsys.readouterr().out


class Push(Scenario):
    """What happens to SITL's robot: a sideways push on the tip, growing over the first 20 simulated seconds."""

    def __init__(self, force_N=(1.5, 0.75, 0.0)):
        self.force = np.asarray(force_N, float)

    def inputs(self, tick):
        return None, self.force * min(1.0, tick / 2000.0)


@pytest.fixture
def sitl_link(program):
    from host.firmware.sitl import Sitl
    from host.protocol.link import Link

    with Sitl(program, rate_hz=100, seed=3, scenario=Push()) as sitl, Link(sitl.port) as link:
        link.handshake()
        yield sitl, link


def test_live_telemetry_reads_back_frame_for_frame(sitl_link, tmp_path):
    rerun_or_skip()
    from host.interop import rerun_view as rv

    sitl, link = sitl_link
    out = tmp_path / "live.rrd"
    view = rv.View("sitl", shape=True, serve=False, save=out)
    source, shapes = [], []
    # by frames, not seconds: the push grows with the tick, so 1000 frames bend the robot as far on any machine
    n = rv.stream(link, view, plant=sitl.robot, frames=1000, deadband_N=(0.5, 0.5, 0.5), on_batch=source.extend)
    view.close()
    assert n == len(source) == 1000
    logged = read_rrd(out)
    ticks = np.array([f.tick for f in source])
    for i, c in enumerate("ABC"):
        for path, field, scale in (("force/tension", "tension_mN", 1e3), ("force/F_int", "f_int_mN", 1e3),
                                   ("external/F_ext", "f_ext_mN", 1e3), ("command/command", "command_nm", 1e6)):
            series = logged[f"/cable/{c}/{path}"][1]
            np.testing.assert_array_equal(series.column("tick").to_numpy(), ticks)
            np.testing.assert_allclose(seconds(series), ticks / 100.0, atol=1e-9)
            np.testing.assert_allclose(scalars(series), [getattr(f, field)[i] / scale for f in source], rtol=1e-12)
    assert logged["/status/mode"][1].column("StateChange:state").to_pylist()[0] == ["idle"]
    backbone = logged["/robot/backbone"][1]
    assert 1 <= backbone.num_rows <= len(source)
    strip = np.array(backbone.column("LineStrips3D:strips").to_pylist()[-1][0])
    length = np.sum(np.linalg.norm(np.diff(strip, axis=0), axis=1))
    h = sitl.robot.config.si("geometry.disk_spacing") * 1000 * sitl.robot.ns
    # the backbone keeps its length (mm), less the few per cent the cables' pull compresses it by
    assert 0.97 * h < length <= h + 1e-6, (length, h)
    np.testing.assert_allclose(strip[0], [0, 0, 0], atol=1e-9)
    assert strip[-1, 0] > 1.0 and strip[-1, 1] > 0.5  # bent the way the tip is pushed
    tendons = logged["/robot/tendons"][1].column("LineStrips3D:labels").to_pylist()[-1]
    assert tendons == ["A", "B", "C"]


def test_host_monitor_view_streams_sitl(tmp_path, capsys):
    rerun_or_skip()
    out = tmp_path / "monitor.rrd"
    assert main(["monitor", "--port", "sitl", "--view", "--seconds", "1.5", "--rrd", str(out),
                 "--lambda", "0.7"]) == 0
    printed = capsys.readouterr().out
    assert "http://127.0.0.1:" in printed  # where the web viewer is
    logged = read_rrd(out)
    series = [logged[p][1] for p in CABLE_SERIES]
    ticks = series[0].column("tick").to_numpy()
    assert len(ticks) > 50 and np.all(np.diff(ticks) == 1)  # every frame, none twice
    assert all(s.num_rows == len(ticks) for s in series)
    np.testing.assert_allclose(scalars(logged["/cable/B/external/deadband_high"][1]), 0.7)
    assert logged["/robot/backbone"][1].num_rows >= 1  # SITL's simulator knows its shape


# ---------------------------------------------------------------------- as a person sees it
def colour_pixels(image: np.ndarray, rgb, tolerance: int = 30) -> np.ndarray:
    return np.all(np.abs(image[..., :3].astype(int) - np.asarray(rgb)) <= tolerance, axis=-1)


def cells(width: int, height: int) -> dict:
    """The screen regions of the view's layout (host.interop.rerun_view.blueprint: columns 1:1:1:1.3, each cable's
    three plots in thirds, the 3-D sketch in the top half of the last column), shrunk a little inside their edges."""
    top, bottom = 40, height - 36  # the viewer's top bar, its collapsed time panel
    unit = width / 4.3
    out = {}
    for k, c in enumerate("ABC"):
        x0, x1 = k * unit, (k + 1) * unit
        for r, group in enumerate(("force", "external", "command")):
            y0, y1 = top + r * (bottom - top) / 3, top + (r + 1) * (bottom - top) / 3
            out[c, group] = (slice(int(y0 + 8), int(y1 - 8)), slice(int(x0 + 8), int(x1 - 8)))
    out["robot"] = (slice(top + 8, int(top + (bottom - top) / 2) - 8), slice(int(3 * unit + 8), width - 8))
    return out


# (cell, quantity, pixels it must cover at least): a plotted 2 px line over a plot's width is ~500 px; the legend's
# dot of the same colour is ~50 px, so a series listed in the legend but not drawn fails
EXPECTED = [((c, group), key, 150) for c in "ABC" for group, keys in
            (("force", ("tension", "F_int")), ("external", ("F_ext", "deadband")), ("command", ("command",)))
            for key in keys] + [("robot", "backbone", 150), ("robot", "disk", 40), ("robot", "tendon", 40)]


def rendered(png: Path) -> list[str]:
    """What the screenshot lacks of EXPECTED: [] when every series and the robot are drawn where they belong."""
    from PIL import Image

    from host.interop.rerun_view import COLOURS

    image = np.asarray(Image.open(png).convert("RGB"))
    regions = cells(image.shape[1], image.shape[0])
    missing = []
    for cell, key, least in EXPECTED:
        found = int(colour_pixels(image[regions[cell]], COLOURS[key]).sum())
        if found < least:
            missing.append(f"{key} in {cell}: {found} px < {least}")
    return missing


STALLED_SHOTS = 60  # screenshots in a row that draw nothing new: the viewer is not going to draw
HANG_MS = 30 * 60 * 1000  # one browser call this long is a hang, whatever the machine


def test_the_web_viewer_shows_the_robots_streams(sitl_link, tmp_path):
    rerun_or_skip()
    playwright = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no Chromium at {CHROMIUM} (Debian: apt-get install chromium)")
    from host.interop import rerun_view as rv

    sitl, link = sitl_link
    view = rv.View("sitl", shape=True, serve=True)
    rv.stream(link, view, plant=sitl.robot, frames=500, deadband_N=(0.5, 0.5, 0.5))
    png = tmp_path / "live-view.png"
    started = time.monotonic()
    missing = ["no screenshot"]
    # the budget is counted in screenshots without progress, not in seconds: on a loaded machine the software
    # renderer draws slower and each screenshot takes longer, and the wait stretches with it
    stalled, shots = 0, 0
    with playwright.sync_playwright() as p:
        browser = p.chromium.launch_persistent_context(
            tempfile.mkdtemp(dir=tmp_path), executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS,
            viewport={"width": 1280, "height": 800})
        try:
            page = browser.new_page()
            page.set_default_timeout(HANG_MS)  # a guard against a hung browser only
            page.set_default_navigation_timeout(HANG_MS)
            page.goto(view.url + "&renderer=webgl")  # WebGPU has no software adapter here; WebGL runs on SwiftShader
            best = None
            while missing and stalled < STALLED_SHOTS:
                page.wait_for_timeout(1000)
                page.screenshot(path=png)
                shots += 1
                missing = rendered(png)
                progress = best is None or len(missing) < best
                best = len(missing) if best is None else min(best, len(missing))
                stalled = 0 if progress else stalled + 1
        finally:
            browser.close()
    if os.environ.get("HOST_VIEW_SCREENSHOT"):
        shutil.copy(png, os.environ["HOST_VIEW_SCREENSHOT"])
    assert not missing, (f"the web viewer did not draw, after {shots} screenshots ({time.monotonic() - started:.0f} "
                         f"s), the last {stalled} without progress: {missing} ({png})")


# --------------------------------------------------------------------------- outputs that must not destroy data
def test_an_rrd_never_replaces_a_file_without_overwrite_nor_lands_inside_the_recording(recording, tmp_path, capsys):
    rerun_or_skip()
    recording = recording.root
    inside = Path(recording) / "part-00000.parquet"
    before = inside.read_bytes() if inside.exists() else None
    assert main(["data", "view", str(recording), "--rrd", str(Path(recording) / "x.rrd")]) == 2
    assert "inside the recording" in capsys.readouterr().err
    if before is not None:
        assert main(["data", "view", str(recording), "--rrd", str(inside), "--overwrite"]) == 2
        assert inside.read_bytes() == before  # the recording's own data untouched
    out = tmp_path / "v.rrd"
    out.write_bytes(b"kept")
    assert main(["data", "view", str(recording), "--rrd", str(out)]) == 2
    assert "give --overwrite" in capsys.readouterr().err and out.read_bytes() == b"kept"
    assert main(["data", "view", str(recording), "--rrd", str(out), "--overwrite"]) == 0
    assert out.stat().st_size > 1000 and not out.with_name("v.rrd.partial").exists()
    # a recording that does not open: one line, and the output's missing directories are not made
    assert main(["data", "view", str(tmp_path / "nope"), "--rrd", str(tmp_path / "new" / "x.rrd")]) == 2
    assert not (tmp_path / "new").exists()


def test_a_web_port_taken_or_out_of_range_is_one_line(recording, capsys):
    import socket

    rerun_or_skip()
    recording = recording.root
    with pytest.raises(SystemExit):
        main(["data", "view", str(recording), "--web-port", "80000"])
    assert "1 to 65535" in capsys.readouterr().err
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["data", "view", str(recording), "--web-port", str(port), "--seconds", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"--web-port {port}" in err, err


def test_monitor_view_refuses_a_missing_port_before_it_starts_a_viewer_or_writes(tmp_path, capsys):
    rerun_or_skip()
    rrd = tmp_path / "left.rrd"
    assert main(["monitor", "--port", str(tmp_path / "ttyNOPE"), "--view", "--rrd", str(rrd), "--seconds", "1"]) == 2
    captured = capsys.readouterr()
    assert "does not exist" in captured.err and "live view" not in captured.out and not rrd.exists()
    assert main(["monitor", "--port", "sitl", "--view", "--rrd", str(tmp_path / "s.mcap"), "--record",
                 str(tmp_path / "s.mcap")]) == 2
    assert "same file" in capsys.readouterr().err and not (tmp_path / "s.mcap").exists()


def test_the_backbone_is_straight_and_full_length_after_a_reset():
    from host.sim import SimulatedRobot, load_config

    robot = SimulatedRobot(load_config(), seed=0)
    fresh = robot.backbone()[0][-1].copy()
    robot.step(np.tile(robot.home_cables() + np.array([6.0, -3.0, -3.0]), (200, 1)))
    assert np.linalg.norm(robot.backbone()[0][-1][:2]) > 1e-3  # bent
    robot.reset(0)
    np.testing.assert_allclose(robot.backbone()[0][-1], fresh, atol=1e-12)
