"""Process entry points and the `vhfi` command line."""
