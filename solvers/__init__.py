"""The solvers: each turns an apparatus and the 64 measured numbers into nine constants.

`analytic` (the note's staged solution, sec. 4.3.1 with Appendix II), `global_fit` (the
note's global minimisation, sec. 4.3.2), `joint` (one fit of all 64 numbers with the
block's offset as a nuisance). Each returns a `result.FitResult`; `projection` holds the
model in the fits' smooth parameters with its analytic Jacobian. A new solver is a module
here with a `fit_*` function of the same signature, and a name in METHODS (which
`virtual_bench.lab.fit` maps to it). Importing this package imports no solver.
"""
#: The solvers by name, in the order the lab runs and reports them.
METHODS = ("analytic", "global", "joint")
