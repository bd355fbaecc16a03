"""PlatformIO platform class of the offline 'native' stand-in: nothing beyond the base behaviour is needed."""

from platformio.public import PlatformBase


class NativePlatform(PlatformBase):
    pass
