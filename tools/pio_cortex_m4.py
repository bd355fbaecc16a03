# PlatformIO pre-script of the STM32 envs: the Cortex-M4 hard-float and link flags of platformio.ini, applied to
# compiling, assembling and linking alike (build_flags alone never reach the linker).
Import("env")  # noqa: F821  (SCons provides it)

cpu = env.GetProjectOption("custom_cpu_flags").split()  # noqa: F821
link = env.GetProjectOption("custom_link_flags").split()  # noqa: F821
env.Append(CCFLAGS=cpu, ASFLAGS=cpu, LINKFLAGS=cpu + link)  # noqa: F821
