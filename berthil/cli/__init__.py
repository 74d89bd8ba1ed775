"""Command-line tools. Each subcommand module imports its heavy dependencies inside ``run``."""
