"""The top floor: the calibration procedure, the calibration job, studies and the CLI.

Named for the arrows of the data flow: `plan` (the acquisition plan) -> `acquire` (taking
it with any camera, into a `session`) -> `measure` (the spots) -> `block_calibration` ->
`fit` (the solvers by name) -> `uncertainty` -> `accuracy` (Freiburg's tests) -> `report`
(with `figures`). `procedure` chains the arrows for any camera, `calibration` adds the
truth of the virtual bench, `job` is the main job (`bcam-lab calibrate`), `results` the
typed values saved in a session folder, `cameras` opens a camera by its spec, `studies`
holds studies and sweeps, `cli` the command line. Only this floor imports from all of
`solvers/`, `scenes/` and `hardware/`.
"""
