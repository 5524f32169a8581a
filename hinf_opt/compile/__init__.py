"""The compiled layer: the symbolic closed loop, sampled rows, modes, the batched and fused
evaluators, the native eigenvalue kernel and the exact oracle the solvers call."""
