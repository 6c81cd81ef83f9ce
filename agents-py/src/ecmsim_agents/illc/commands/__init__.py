"""The ``illc`` subcommands, one module each (dispatched by illc/cli.py)."""
