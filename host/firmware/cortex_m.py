"""Counting the instructions a firmware function executes on an emulated Cortex-M4 (unicorn), deterministically.

The ELF's allocated sections are placed at their run addresses (so .data needs no copy), its constructors run,
and then each call starts at a function's address with arguments in r0-r3 and returns to a stop address. Every
executed instruction is counted, so a count is the same on every machine and every run.
"""

from __future__ import annotations

from pathlib import Path

from elftools.elf.elffile import ELFFile
from unicorn import UC_ARCH_ARM, UC_HOOK_CODE, UC_MODE_MCLASS, UC_MODE_THUMB, Uc, UcError
from unicorn import arm_const as arm

FLASH, FLASH_SIZE = 0x08000000, 1 << 20
RAM, RAM_SIZE = 0x20000000, 256 << 10
SCRATCH = RAM + RAM_SIZE - (64 << 10)  # arguments the host passes by pointer (below the stack)
STACK_TOP = RAM + RAM_SIZE
STOP = FLASH + 0x100  # inside the vector table: never executed, a call returns here


class CortexMError(RuntimeError):
    pass


class CortexM4:
    def __init__(self, elf: str | Path):
        self.uc = Uc(UC_ARCH_ARM, UC_MODE_THUMB | UC_MODE_MCLASS)
        self.uc.ctl_set_cpu_model(arm.UC_CPU_ARM_CORTEX_M4)
        self.uc.mem_map(FLASH, FLASH_SIZE)
        self.uc.mem_map(RAM, RAM_SIZE)
        self.symbols: dict[str, int] = {}
        with open(elf, "rb") as f:
            image = ELFFile(f)
            for section in image.iter_sections():
                if section["sh_flags"] & 2 and section["sh_type"] == "SHT_PROGBITS" and section["sh_size"]:
                    self.uc.mem_write(section["sh_addr"], section.data())  # SHF_ALLOC at its run address
            for sym in image.get_section_by_name(".symtab").iter_symbols():
                if sym.name:
                    self.symbols[sym.name] = sym["st_value"]
        self.count = 0
        self.uc.hook_add(UC_HOOK_CODE, self._count)
        start, end = self.symbols["__init_array_start"], self.symbols["__init_array_end"]
        for addr in range(start, end, 4):
            self.call_address(int.from_bytes(self.uc.mem_read(addr, 4), "little"))

    def _count(self, uc, address, size, user_data):
        self.count += 1

    def call_address(self, address: int, *args: int) -> tuple[int, int]:
        """(r0 on return, instructions executed)."""
        if len(args) > 4:
            raise CortexMError("at most four register arguments")
        for reg, value in zip((arm.UC_ARM_REG_R0, arm.UC_ARM_REG_R1, arm.UC_ARM_REG_R2, arm.UC_ARM_REG_R3), args):
            self.uc.reg_write(reg, value & 0xFFFFFFFF)
        self.uc.reg_write(arm.UC_ARM_REG_SP, STACK_TOP)
        self.uc.reg_write(arm.UC_ARM_REG_LR, STOP | 1)
        self.count = 0
        try:
            self.uc.emu_start(address | 1, STOP, count=50_000_000)
        except UcError as exc:
            pc = self.uc.reg_read(arm.UC_ARM_REG_PC)
            raise CortexMError(f"emulation stopped at pc {pc:#010x}: {exc}") from None
        return self.uc.reg_read(arm.UC_ARM_REG_R0), self.count

    def call(self, name: str, *args: int) -> tuple[int, int]:
        if name not in self.symbols:
            raise CortexMError(f"the image has no function {name}")
        return self.call_address(self.symbols[name] & ~1, *args)

    def put(self, offset: int, data: bytes) -> int:
        """Copy bytes into the scratch area; returns their address."""
        self.uc.mem_write(SCRATCH + offset, data)
        return SCRATCH + offset

    def get(self, address: int, size: int) -> bytes:
        return bytes(self.uc.mem_read(address, size))
