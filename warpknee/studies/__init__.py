"""Studies that load the knee: compression and passive flexion (no muscles)."""
