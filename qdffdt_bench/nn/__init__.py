"""Plain ``nn.Module``s: no I/O, no config parsing, no logging (docs/design.md §6.3)."""
