"""GI Map Tree farm: the store's server side. `python -m farm bake|scene ...`."""
