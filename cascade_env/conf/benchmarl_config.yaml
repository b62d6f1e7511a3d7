# The primary config of `python -m cascade_env.benchmarl_task` (cascade_env.benchmarl_task.main):
# BenchMARL's own conf/config.yaml with this package's task as the default, and BenchMARL's config
# folder (experiment, algorithm, model) after this one on hydra's search path.
defaults:
  - experiment: base_experiment
  - algorithm: mappo
  - task: cascade_formation/formation
  - model: layers/mlp
  - model@critic_model: layers/mlp
  - _self_

hydra:
  searchpath:
    - pkg://benchmarl.conf

seed: 0
