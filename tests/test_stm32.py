"""The STM32F4 images: cross-built from platformio.ini's flags, within their size goals, and the QEMU image
bit-identical to the native build on the same closed-loop run; the emulated pipeline matches the specification."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from host import weights_blob as wb
from host.commands import set_mode, upload_weights
from host.firmware import ROOT
from host.link import Link
from host.sitl import Sitl, Trace
from host.xbuild import BOARD_ENVS, PREFIX, STM32_ENVS, _option, _read_ini, build, env_flags, symbols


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


def test_cross_build_uses_platformio_flags_and_fails_on_warnings(tmp_path):
    ini = _read_ini(ROOT / "platformio.ini")
    common = _option(ini, "env", "build_flags").split()
    flags = env_flags("nucleo_f446re")
    for f in common + _option(ini, "stm32", "custom_cpu_flags").split():
        if not f.startswith("-I"):
            assert f in flags.compile, f
    assert "-mfloat-abi=hard" in flags.link and "-DTC_BOARD_NUCLEO_F446RE" in flags.compile
    src = tmp_path / "warn.cpp"
    src.write_text("int f() { int unused = 1; return 0; }\n")
    r = subprocess.run([PREFIX + "g++", *flags.compile, "-c", str(src), "-o", str(tmp_path / "warn.o")],
                       capture_output=True, text=True)
    assert r.returncode != 0 and "unused" in r.stderr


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
    from host.budget import DEFAULT_BLOBS, count_model
    from host.cortex_m import CortexM4

    for hidden, path in DEFAULT_BLOBS.items():
        cm = CortexM4(images["qemu_netduinoplus2"].elf)
        counts = count_model(cm, path.read_bytes(), ticks=4, seed=hidden)  # raises on any mismatch
        assert counts["hidden"] == hidden
        assert counts["model_step_and_control"] > 10 * counts["control_only"]  # the LSTM did run
        again = count_model(CortexM4(images["qemu_netduinoplus2"].elf), path.read_bytes(), ticks=4, seed=hidden)
        assert again == counts  # instruction counts are deterministic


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
