"""rl-baselines3-zoo interop: `convert` imports and exports zoo hyperparameter entries, `syntax` reads what the
zoo writes as Python (by `ast`, nothing evaluated) and its OrderedDict YAML tag, `export_run` writes a run folder
in the zoo's layout and `hub` the folder a push to the Hugging Face Hub uploads; `hook` and `with_envs` register
the GridNav environments in the zoo's scripts that have no ``--gym-packages``."""
