"""Flashing keeps the stored parameters: each upload file, applied to a board's flash the way its loader does
(erasing only the sectors it writes), leaves the parameter set the firmware saved, and the firmware still loads it."""

from __future__ import annotations

import pytest

from host.firmware import flash_image as fi
from host.protocol import messages as pm
from host.protocol.commands import params_message
from host.protocol.link import Link
from host.firmware.sitl import Sitl
from host.firmware.xbuild import BOARD_ENVS, build

SITL_SECTOR = 16 * 1024  # the SITL flash file: 8 sectors of 16 KB, the parameter slots at sectors 6 and 7
SITL_PARAM_SECTORS = (6, 7)
FLASH_BYTES = {"nucleo_f446re": 512 * 1024, "adafruit_feather_f405": 1024 * 1024}


@pytest.fixture(scope="module")
def images():
    return {env: build(env) for env in BOARD_ENVS}


@pytest.fixture(scope="module")
def stored_parameters(program, tmp_path_factory):
    """The two parameter sectors as the firmware leaves them after saving a set whose boot mode is hold."""
    flash = tmp_path_factory.mktemp("sitl") / "flash.bin"
    with Sitl(program, flash=flash) as sitl, Link(sitl.port) as link:
        hello = link.handshake()
        assert hello.mode == pm.Mode.IDLE  # a blank board boots idle
        home = sitl.robot.home_cables() + 1.0
        link.request(params_message(hello.control_rate_hz, home, boot_mode="hold", save=True))
    raw = flash.read_bytes()
    return [raw[k * SITL_SECTOR:(k + 1) * SITL_SECTOR] for k in SITL_PARAM_SECTORS]


def boot_mode_of(program, tmp_path, sectors) -> pm.Mode:
    """Boot the firmware on a flash whose parameter sectors hold `sectors`: the mode it enters at power-on."""
    image = bytearray(b"\xff" * (8 * SITL_SECTOR))
    for k, data in zip(SITL_PARAM_SECTORS, sectors):
        image[k * SITL_SECTOR:(k + 1) * SITL_SECTOR] = data
    path = tmp_path / "booted.bin"
    path.write_bytes(bytes(image))
    with Sitl(program, flash=path) as sitl, Link(sitl.port) as link:
        return pm.Mode(link.handshake().mode)


def upload(way: str, im) -> list[fi.Region]:
    """What each loader writes, in its order: dfu-util the DfuSe file's elements, OpenOCD (PlatformIO's stlink)
    the ELF's runs, st-flash one file per region."""
    if way == "dfu":
        vid, pid, elements = fi.read_dfuse(im.dfu.read_bytes())
        assert (vid, pid) == (fi.ST_DFU_VID, fi.ST_DFU_PID)
        return elements
    if way == "openocd":
        return fi.openocd_runs(fi.elf_regions(im.elf))
    return [fi.Region(address, path.read_bytes()) for path, address in im.region_bins]


@pytest.mark.parametrize("env", BOARD_ENVS)
@pytest.mark.parametrize("way", ["dfu", "openocd", "st-flash"])
def test_an_upload_over_a_stored_parameter_set_keeps_it(program, tmp_path, images, stored_parameters, env, way):
    im = images[env]
    flash = fi.Flash(FLASH_BYTES[env])
    for region in upload(way, im):  # the board's first image
        flash.write_like_a_loader(region)
    for k, data in zip(fi.PARAM_SECTORS, stored_parameters):  # then the firmware saves its parameters
        flash.put_sector(k, data)
    erased = set()
    for region in upload(way, im):  # and the next upload
        erased |= set(flash.write_like_a_loader(region))
    assert not erased & set(fi.PARAM_SECTORS + fi.WEIGHT_SECTORS)
    assert [flash.sector(k)[:len(d)] for k, d in zip(fi.PARAM_SECTORS, stored_parameters)] == stored_parameters
    for region in fi.elf_regions(im.elf):  # the whole image landed
        assert flash.read(region.address, len(region.data)) == region.data
    kept = [flash.sector(k)[:SITL_SECTOR] for k in fi.PARAM_SECTORS]
    assert boot_mode_of(program, tmp_path, kept) == pm.Mode.HOLD  # the firmware still reads them


def test_the_plain_bin_from_the_flash_origin_would_erase_them(program, tmp_path, images, stored_parameters):
    # what `upload_protocol = dfu` did before (dfu-util -s 0x08000000 with firmware.bin), and st-flash with it
    im = images["adafruit_feather_f405"]
    flash = fi.Flash()
    for k, data in zip(fi.PARAM_SECTORS, stored_parameters):
        flash.put_sector(k, data)
    erased = flash.write_like_a_loader(fi.Region(fi.FLASH_BASE, im.bin.read_bytes()))
    assert set(fi.PARAM_SECTORS) <= set(erased)
    kept = [flash.sector(k)[:SITL_SECTOR] for k in fi.PARAM_SECTORS]
    assert boot_mode_of(program, tmp_path, kept) == pm.Mode.IDLE  # the defaults: the saved set is gone


def test_the_dfuse_file_holds_the_vector_table_last_and_nothing_in_the_kept_sectors(images):
    for env, im in images.items():
        _, _, elements = fi.read_dfuse(im.dfu.read_bytes())
        regions = fi.elf_regions(im.elf)
        assert sorted(elements, key=lambda r: r.address) == regions, env
        # dfu-util leaves (-s :leave) with the loader's pointer at the last chunk: the vector table, one transfer
        assert elements[-1].address == fi.FLASH_BASE and len(elements[-1].data) <= fi.ONE_TRANSFER
        assert int.from_bytes(elements[-1].data[:4], "little") == 0x20000000 + 128 * 1024  # its initial stack
        for r in elements:
            assert not set(fi.sectors_of(r.address, len(r.data))) & {1, 2, 6, 7}, (env, hex(r.address))


def test_images_and_files_that_would_lose_the_parameters_are_refused(images):
    with pytest.raises(fi.FlashImageError, match="sector.s. 1"):
        fi.check_keeps([fi.Region(0x08004000, b"\0" * 16)])
    with pytest.raises(fi.FlashImageError, match="6"):
        fi.check_keeps([fi.Region(0x0803F000, b"\0" * 0x2000)])  # runs from sector 5 into 6
    code = fi.Region(0x0800C000, b"\1" * 64)
    with pytest.raises(fi.FlashImageError, match="vector table"):
        fi.dfuse([code])
    with pytest.raises(fi.FlashImageError, match="one DFU transfer"):
        fi.dfuse([fi.Region(fi.FLASH_BASE, b"\0" * (fi.ONE_TRANSFER + 4)), code])
    data = bytearray(images["nucleo_f446re"].dfu.read_bytes())
    data[300] ^= 0x40
    with pytest.raises(fi.FlashImageError, match="CRC"):
        fi.read_dfuse(bytes(data))


def test_openocd_joins_regions_only_across_less_than_a_whole_sector():
    a, near, far = fi.Region(fi.FLASH_BASE, b"\1" * 16), fi.Region(0x08004010, b"\2"), fi.Region(0x08008000, b"\3")
    assert len(fi.openocd_runs([a, near])) == 1  # sector 1 is not wholly free: padded, written, erased
    assert len(fi.openocd_runs([a, far])) == 2  # sector 1 lies wholly in the gap: two runs


def test_host_flash_suggests_uploads_that_keep_the_parameters(images):
    from host.cli.firmware import _manual_upload

    feather = _manual_upload("adafruit_feather_f405", images["adafruit_feather_f405"])
    assert "-s :leave" in feather and str(images["adafruit_feather_f405"].dfu) in feather
    nucleo = _manual_upload("nucleo_f446re", images["nucleo_f446re"])
    for path, address in images["nucleo_f446re"].region_bins:
        assert f"write {path} 0x{address:08x}" in nucleo
    assert "firmware.bin" not in feather + nucleo  # the file that spans the parameter sectors is never offered
