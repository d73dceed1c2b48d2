"""rl-baselines3-zoo interop: `convert` imports and exports zoo hyperparameter entries, `syntax` reads what the
zoo writes as Python (by `ast`, nothing evaluated) and its OrderedDict YAML tag."""
