"""One module per ``replay`` subcommand."""
