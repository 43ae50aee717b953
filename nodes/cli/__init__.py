"""The `vhfi` command: the parser, the command table, one module per subcommand."""
