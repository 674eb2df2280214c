"""The `mmqn` command line. Each subcommand imports only what it needs."""
