"""The model layer: plants, weights, loops, parameters, controller structures, terms and
the `Problem` that declares them.  Imports nothing above it (no compiling, no solver)."""
