"""What a run writes and reads back: run directories, checkpoints, the typed summary."""
