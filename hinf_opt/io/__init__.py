"""Input and output: safe file writing, checks against the shipped JSON schemas, loaders for
models made by other tools."""
