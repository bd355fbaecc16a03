"""The STM32F4 images: cross-built from platformio.ini's flags, within their size goals, and the QEMU image
bit-identical to the native build on the same closed-loop run; the emulated pipeline matches the specification."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from host.fixedpoint import blob as wb
from host.protocol.commands import params_message, set_mode, upload_weights
from host.firmware.pio import ROOT
from host.protocol.link import Link
from host.firmware.sitl import Sitl, Trace
from host.firmware.xbuild import BOARD_ENVS, PREFIX, STM32_ENVS, build, env_flags, symbols


@pytest.fixture(scope="module")
def images():
    return {env: build(env) for env in STM32_ENVS}


def test_board_images_fit_their_flash_and_ram_goals(images):
    for env in BOARD_ENVS:
        im = images[env]
        assert 40_000 < im.flash <= 96 * 1024, (env, im.flash)  # the 41 KB default weights are inside
        assert im.ram <= 32 * 1024, (env, im.ram)


def test_vector_table_starts_the_image_at_reset(images):
    for env, im in images.items():
        head = im.bin.read_bytes()[:8]
        stack, reset = int.from_bytes(head[:4], "little"), int.from_bytes(head[4:], "little")
        syms = symbols(im.elf)
        assert stack == 0x20000000 + 128 * 1024, env
        assert reset == syms["reset_handler"][0] | 1, env  # a Thumb address


CPU = ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"]


@pytest.mark.parametrize("env, define", [("nucleo_f446re", "-DTC_BOARD_NUCLEO_F446RE"),
                                         ("adafruit_feather_f405", "-DTC_BOARD_FEATHER_F405"),
                                         ("qemu_netduinoplus2", "-DTC_BOARD_QEMU")])
def test_cross_build_uses_platformio_flags_and_fails_on_warnings(tmp_path, env, define):
    # platformio.ini's flags written out by hand, not read back through a parser: [stm32]'s custom_cpu_flags, then
    # build_flags (the env's own after [stm32]'s, after [env]'s, -I made absolute), then the library's include
    flags = env_flags(env)
    assert flags.compile == [*CPU, "-std=c++17", "-fno-exceptions", "-fno-rtti", "-fno-strict-aliasing", "-Wall",
                             "-Wextra", "-Werror", "-O2", f"-I{ROOT / 'firmware' / 'weights'}", "-ffunction-sections",
                             "-fdata-sections", "-fno-threadsafe-statics", define,
                             f"-I{ROOT / 'firmware' / 'lib' / 'core'}"]
    assert flags.link == [*CPU, "-nostartfiles", "-Wl,--gc-sections", "--specs=nano.specs", "--specs=nosys.specs"]
    assert flags.ldscript == ROOT / "firmware" / "src" / "stm32" / "stm32f4.ld"
    # +<stm32/> under src_dir, then the core library; never the native program
    expected = sorted((ROOT / "firmware" / "src" / "stm32").rglob("*.cpp")) + sorted(
        (ROOT / "firmware" / "lib" / "core").rglob("*.cpp"))
    assert flags.sources == expected and any(p.name == "app.cpp" for p in expected)
    src = tmp_path / "warn.cpp"
    src.write_text("int f() { int unused = 1; return 0; }\n")
    r = subprocess.run([PREFIX + "g++", *flags.compile, "-c", str(src), "-o", str(tmp_path / "warn.o")],
                       capture_output=True, text=True)
    assert r.returncode != 0 and "unused" in r.stderr


def test_cross_build_flags_come_from_the_project_file(tmp_path):
    """Another project file, other flags: xbuild follows extends, [env]'s defaults and ${section.key} there too."""
    (tmp_path / "src" / "board").mkdir(parents=True)
    (tmp_path / "src" / "board" / "main.cpp").write_text("int main() { return 0; }\n")
    (tmp_path / "src" / "other").mkdir()
    (tmp_path / "src" / "other" / "skip.cpp").write_text("\n")
    (tmp_path / "lib" / "util").mkdir(parents=True)
    (tmp_path / "lib" / "util" / "u.cpp").write_text("\n")
    (tmp_path / "platformio.ini").write_text(
        "[platformio]\nsrc_dir = src\nlib_dir = lib\n\n"
        "[env]\nbuild_flags = -std=c++20 -Os -Iinc\n\n"
        "[base]\ncustom_cpu_flags = -mcpu=cortex-m0plus -mthumb\ncustom_link_flags = -Wl,--gc-sections\n"
        "build_src_filter = +<board/>\nboard_build.ldscript = board.ld\n"
        "build_flags =\n    ${env.build_flags}\n    -DBASE=1\n\n"
        "[env:mine]\nextends = base\nbuild_flags = ${base.build_flags} -DMINE\n")
    flags = env_flags("mine", tmp_path / "platformio.ini")
    assert flags.compile == ["-mcpu=cortex-m0plus", "-mthumb", "-std=c++20", "-Os", f"-I{tmp_path / 'inc'}",
                             "-DBASE=1", "-DMINE", f"-I{tmp_path / 'lib' / 'util'}"]
    assert flags.link == ["-mcpu=cortex-m0plus", "-mthumb", "-Wl,--gc-sections"]
    assert flags.sources == [tmp_path / "src" / "board" / "main.cpp", tmp_path / "lib" / "util" / "u.cpp"]
    assert flags.ldscript == tmp_path / "board.ld"


class Pushes(Trace):
    """Presses on the tip now and then, so the compliant controller has work to do."""

    def inputs(self, tick):
        if 150 <= tick % 300 < 230:
            return None, np.array([0.0, 1.5, 0.0])
        return None, None


def _closed_loop(qemu: bool, rate_hz: int, ticks: int, blob: bytes | None = None):
    trace = Pushes()
    with Sitl(rate_hz=rate_hz, seed=11, scenario=trace, paced=True, qemu=qemu) as sitl:
        with Link(sitl.port) as link:
            sitl.attach(link)
            hello = link.handshake()
            if blob is not None:
                upload_weights(link, blob)
                hello = link.handshake()
            link.request(params_message(rate_hz, sitl.robot.home_cables()))  # a fresh board's servos wait for a home
            set_mode(link, "compliant")
            sitl.advance(ticks)
            frames = link.telemetry_through(sitl.tick)
    commands = np.array([r[5] for r in trace.rows])
    states = [(r[6], r[7]) for r in trace.rows]
    telemetry = [(t.tick, t.mode, t.faults, tuple(t.command_nm), tuple(t.tension_mN), tuple(t.f_int_mN),
                  tuple(t.f_ext_mN), t.bad_frames) for t in frames]
    return hello, commands, states, telemetry


@pytest.mark.parametrize("rate_hz,ticks", [(100, 700), (1000, 1500)])
def test_qemu_image_is_bit_identical_to_the_native_build(images, rate_hz, ticks):
    native = _closed_loop(False, rate_hz, ticks)
    emulated = _closed_loop(True, rate_hz, ticks)
    assert native[0].model_id == emulated[0].model_id and emulated[0].control_rate_hz == rate_hz
    moved = np.ptp(native[1], axis=0)
    assert moved.max() > 0.5  # the controller did move the cables (mm)
    assert np.array_equal(native[1], emulated[1])
    assert native[2] == emulated[2]
    assert len(native[3]) > ticks // 2 and native[3] == emulated[3]


def test_weights_uploaded_into_the_emulated_flash_run_bit_identically(images):
    blob = (ROOT / "models" / "lstm32-weights" / "weights.bin").read_bytes()
    native = _closed_loop(False, 100, 400, blob)
    emulated = _closed_loop(True, 100, 400, blob)
    assert emulated[0].hidden == 32 and bytes(emulated[0].model_id) == bytes(wb.check(blob).model_id)
    assert np.array_equal(native[1], emulated[1]) and native[3] == emulated[3]


def test_emulated_cortex_m4_pipeline_matches_the_python_specification(images):
    from host.firmware.budget import DEFAULT_BLOBS, count_model
    from host.firmware.cortex_m import CortexM4

    for hidden, path in DEFAULT_BLOBS.items():
        cm = CortexM4(images["qemu_netduinoplus2"].elf)
        counts = count_model(cm, path.read_bytes(), ticks=4, seed=hidden)  # raises on any mismatch
        assert counts["hidden"] == hidden
        assert counts["model_step_and_control"] > 10 * counts["control_only"]  # the LSTM did run
        again = count_model(CortexM4(images["qemu_netduinoplus2"].elf), path.read_bytes(), ticks=4, seed=hidden)
        assert again == counts  # instruction counts are deterministic


class _EmulatedModels:
    """Stand-alone LSTMs of the QEMU image stepped in the Cortex-M4 emulator (bench.cpp's tc_bench_model_*)."""

    def __init__(self, elf):
        from host.firmware.cortex_m import CortexM4

        self.cm = CortexM4(elf)
        self.next_blob = 0

    def bind(self, blob: bytes) -> int:
        addr = self.cm.put(self.next_blob, blob)
        self.next_blob += (len(blob) + 7) // 8 * 8
        return self.cm.call("tc_bench_model_bind", addr, len(blob))[0]

    def step(self, hidden: int, q_nm) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """F_int, h, c after one step, and the instructions it took."""
        q = self.cm.put(60_000, np.asarray(q_nm, "<i4").tobytes())
        out = self.cm.put(60_100, bytes(4 * (3 + 2 * hidden)))
        _, count = self.cm.call("tc_bench_model_step", hidden, q, out)
        v = np.frombuffer(self.cm.get(out, 4 * (3 + 2 * hidden)), "<i4").astype(np.int64)
        return v[:3], v[3:3 + hidden], v[3 + hidden:], count


def _saturating(q: "wb.fx.QuantizedLSTM") -> bytes:
    """The model with its input, forget and candidate gates pinned open (and the candidate negative for half the
    units), the cell at its finest format: cells run into both int32 limits within ~130 steps."""
    h = q.hidden
    arrays = q.arrays()
    frac, bias = arrays["lstm_frac"].copy(), arrays["lstm_bias"].copy()
    frac[:3 * h] = 10  # shift 14: a bias of 2^35 is a pre-activation of 2^21, far beyond int16
    bias[:2 * h] = 1 << 35
    bias[2 * h:3 * h] = np.where(np.arange(h) < h // 2, 1 << 35, -(1 << 35))
    arrays.update(lstm_frac=frac, lstm_bias=bias)
    return wb.pack(wb.fx.QuantizedLSTM(h, 24, q.head_frac, q.lambda_mN, q.model_id, q.model_rate_hz, **arrays))


def _unbounded(q: "wb.fx.QuantizedLSTM") -> bytes:
    """One gate bias beyond the M4 loops' 2^35 bound: the image must take its portable path for this blob."""
    arrays = q.arrays()
    bias = arrays["lstm_bias"].copy()
    bias[5] = (1 << 36) + 12345
    arrays.update(lstm_bias=bias)
    return wb.pack(wb.fx.QuantizedLSTM(q.hidden, q.cell_frac, q.head_frac, q.lambda_mN, q.model_id,
                                       q.model_rate_hz, **arrays))


def test_emulated_lstm_matches_the_specification_at_saturation_and_off_the_fast_path(images):
    rng = np.random.default_rng(7)
    q32 = wb.unpack((ROOT / "models" / "lstm32-weights" / "weights.bin").read_bytes())
    q64 = wb.unpack((ROOT / "firmware" / "weights" / "weights.bin").read_bytes())
    blobs = {"saturating": _saturating(q32), "unbounded": _unbounded(q32), "lstm64": wb.pack(q64)}
    models = {name: wb.unpack(b) for name, b in blobs.items()}
    emulated = {}
    for name in ("saturating", "unbounded", "lstm64"):  # one emulator each: a model per size at a time
        emulated[name] = _EmulatedModels(images["qemu_netduinoplus2"].elf)
        assert emulated[name].bind(blobs[name]) == models[name].hidden
    # the saturating model and LSTM-64 also alternate in one emulator, so its records are refilled each step
    shared = _EmulatedModels(images["qemu_netduinoplus2"].elf)
    assert shared.bind(blobs["saturating"]) == 32 and shared.bind(blobs["lstm64"]) == 64

    steps = 160
    commands = (14_500_000 + np.cumsum(rng.integers(-400_000, 400_000, size=(steps, 3)), axis=0)).astype(np.int64)
    state = {name: m.zero_state(1) for name, m in models.items()}
    counts = {name: [] for name in models}
    saturated_at = []
    for t in range(steps):
        for name, m in models.items():
            state[name], f_int = m.step(state[name], commands[t][None])
            h, c = state[name][0][0], state[name][1][0]
            runs = [emulated[name]] + ([shared] if name in ("saturating", "lstm64") else [])
            for em in runs:
                got_f, got_h, got_c, count = em.step(m.hidden, commands[t])
                assert np.array_equal(got_f, f_int[0]) and np.array_equal(got_h, h) and np.array_equal(got_c, c), \
                    f"{name}: step {t} differs from host/fixedpoint/spec.py"
                if em is emulated[name]:
                    counts[name].append(count)
            if name == "saturating":
                saturated_at.append((np.sum(c == 2**31 - 1), np.sum(c == -2**31)))
    # the cells did reach both limits during the run, not only at its end
    first = next(t for t, (hi, lo) in enumerate(saturated_at) if hi and lo)
    assert first < steps - 10 and saturated_at[-1][0] >= 8 and saturated_at[-1][1] >= 8
    # the unbounded blob ran the portable path: at least a third more instructions than the same size's M4 loops
    assert np.median(counts["unbounded"]) > 1.33 * np.median(counts["saturating"])


def test_flash_compiles_the_models_weights_into_the_board_image(tmp_path, capsys):
    from host.cli import main

    assert main(["flash", str(ROOT / "models" / "lstm32.pt"), "--env", "nucleo_f446re", "--no-upload"]) == 0
    out = capsys.readouterr().out
    image = ROOT / ".pio" / "flash" / "nucleo_f446re" / "xbuild" / "firmware.bin"
    blob = (ROOT / ".pio" / "flash" / "nucleo_f446re" / "weights" / "weights.bin").read_bytes()
    assert wb.check(blob).hidden == 32 and "LSTM-32" in out
    assert blob in image.read_bytes()  # the board boots with these weights when its flash slots are empty


@pytest.mark.parametrize("argv,message", [
    (["flash", "no-such-model.pt", "--env", "nucleo_f446re"], "no model file"),
    (["flash", "models/lstm32.pt", "--env", "uno"], "--env must be one of"),
    (["xbuild", "--env", "uno"], "no [env:uno]"),
])
def test_board_commands_reject_bad_input_in_one_line(argv, message, capsys):
    from host.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
