"""Firmware tools: PlatformIO, cross-builds, QEMU, SITL, instruction counts, fuzzing and code generation."""
