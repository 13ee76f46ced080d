"""semmap application: the typer CLI, the Rerun logger and blueprint, the viser tuning panel, and
the runner that moves frames between threads. Imported as ``semmap_app`` (folder ``app/``)."""
