"""canmon learn: fit the monitor to an engine from its own healthy recordings."""
