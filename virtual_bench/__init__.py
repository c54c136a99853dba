"""The virtual BCAM calibration lab: `virtual_bench.core` (the ground floor: frames, the nine
constants, camera, sensors, apparatus, bench, the field's formats, spots) and
`virtual_bench.lab` (the procedure, the job, studies, the CLI). Importing this package
imports neither floor."""
