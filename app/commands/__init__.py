"""One module per CLI command; each decorates its function with ``@cli.command()``."""
