# PlatformIO post-script of the STM32 envs: every upload keeps the stored parameters (flash sectors 1-2) and weights.
#
# ststm32's builder uploads firmware.bin from 0x08000000 for dfu, serial, jlink and mbed; that file spans the
# parameter sectors as filler, so each of those uploads erased the saved parameters. Here:
# - dfu: dfu-util gets firmware.dfu instead, a DfuSe file with one element per flash region (host/firmware/flash_image.py),
#   and `-s :leave` (dfu-util refuses an address with a DfuSe file); it erases only the sectors the elements cover.
# - OpenOCD (stlink, cmsis-dap): the builder already programs the ELF when the board names no upload offset, and
#   OpenOCD does not write across a gap of a whole sector: kept as it is, checked below.
# - anything else writes the .bin: the upload stops with a message instead of erasing the parameters.
# Every build also checks that no part of the image lies in the parameter or weight sectors.
import importlib.util
import os
import sys

Import("env")  # noqa: F821  (SCons provides it)

_spec = importlib.util.spec_from_file_location(
    "tc_flash_image", os.path.join(env.subst("$PROJECT_DIR"), "host", "flash_image.py"))  # noqa: F821
fi = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = fi  # its dataclasses look their module up there
_spec.loader.exec_module(fi)

board = env.BoardConfig()  # noqa: F821
elf = os.path.join("$BUILD_DIR", "${PROGNAME}.elf")
dfu = os.path.join("$BUILD_DIR", "${PROGNAME}.dfu")
protocol = env.subst("$UPLOAD_PROTOCOL")  # noqa: F821


def _regions(node):
    regions = fi.elf_regions(str(node))
    fi.check_keeps(regions)
    return regions


def check_image(target, source, env):  # noqa: ARG001
    try:
        _regions(target[0])
    except fi.FlashImageError as exc:
        print(f"error: {exc}")
        return 1
    return 0


def make_dfuse(target, source, env):  # noqa: ARG001
    vid, pid = (int(v, 16) for v in board.get("build.hwids", [["0x0483", "0xDF11"]])[0])
    try:
        data = fi.dfuse(_regions(source[0]), vid=vid, pid=pid)
    except fi.FlashImageError as exc:
        print(f"error: {exc}")
        return 1
    with open(str(target[0]), "wb") as f:
        f.write(data)
    return 0


def refuse(target, source, env):  # noqa: ARG001
    print(f"error: upload_protocol = {protocol} writes firmware.bin from 0x08000000, which erases the stored "
          "parameters in flash sectors 1-2; use stlink, cmsis-dap or dfu (see tools/pio_upload.py)")
    return 1


env.AddPostAction(elf, env.VerboseAction(check_image, "Checking that $TARGET leaves sectors 1-2, 6-7 alone"))  # noqa: F821

if protocol == "dfu":
    dfu_file = env.Command(dfu, elf, env.VerboseAction(make_dfuse, "Building $TARGET"))  # noqa: F821
    env.Default(dfu_file)  # noqa: F821
    flags = list(env.get("UPLOADERFLAGS", []))  # noqa: F821
    flags[flags.index("-s") + 1] = ":leave"  # the builder's "0x08000000:leave"
    env.Replace(UPLOADERFLAGS=flags, UPLOADCMD='$UPLOADER $UPLOADERFLAGS "%s"' % env.subst(dfu))  # noqa: F821
    env.Depends("upload", dfu_file)  # noqa: F821
elif env.subst("$UPLOADER") == "openocd" and not board.get("upload.offset_address", ""):  # noqa: F821
    pass  # OpenOCD's `program` gets the ELF: the vector table and the code, written as two runs
else:
    env.AddPreAction("upload", env.VerboseAction(refuse, "Checking upload_protocol"))  # noqa: F821
