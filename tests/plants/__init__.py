"""Plants from outside festgp, driven through ``--plant module:factory`` (docs/plants.md)."""
