"""Plants other than the built-in simulator: small analytic robots that show (and test) the plant interface."""
