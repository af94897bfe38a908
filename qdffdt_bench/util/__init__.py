"""Ground floor: errors, file reads and writes, signals, progress, plots, memory, precision."""
