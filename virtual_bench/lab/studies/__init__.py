"""Studies and sweeps over benches: many calibrations, one table (the sweep issue fills it)."""
