"""Studies that train, evaluate and report: the spec, the runner and the directory layout."""
