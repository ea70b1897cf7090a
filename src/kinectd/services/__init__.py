"""Long-running loops that wire drivers, the core and the transport (capture, fusion)."""
