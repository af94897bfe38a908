"""The plugin contract: the Suite a plugin implements and the registry it registers into."""
