"""The 40 kHz data plane between processes: shared-memory layouts, atomics, tick barrier."""
