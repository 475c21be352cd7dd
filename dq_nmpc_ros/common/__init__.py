"""Infrastructure shared by every layer: config types (config_io) and install paths."""
