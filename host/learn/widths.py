"""The play-operator widths of host.learn.hysteresis, in a module without numpy, so that the CLI's help can show them
without paying numpy's import at every start."""

PLAY_WIDTHS_MM = (0.05, 0.2, 0.5, 1.0)  # `host train --play`: from the servo deadband to the guides' friction band
PI_WIDTHS_MM = (0.02, 0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0)  # the Prandtl–Ishlinskii baseline's operators
