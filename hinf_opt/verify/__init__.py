"""Independent checks of a design: the numeric closed loop, exact norms, certification,
verdicts and the `Result`."""
