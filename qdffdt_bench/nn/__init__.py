"""Plain ``nn.Module``s: no I/O, no config parsing, no logging (DESIGN §6.4)."""
