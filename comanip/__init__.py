"""The ``comanip`` command line: one console script with a subcommand per process or tool."""
