"""The mission domain and the composition root (config, ordering, plan, service, CLI)."""
