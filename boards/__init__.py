"""uOmodri firmware emulation: pure tick logic, shared by every executor."""
