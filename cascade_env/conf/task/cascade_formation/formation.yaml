# The formation task's defaults for BenchMARL (cascade_env.benchmarl_task): the keywords of
# cascade_env.torchrl.make_env, and render. Any other CascadeFormationConfig field may be added here, or on hydra's
# command line with a plus (+task.dtype=float32, +task.terminate_on_collision=false).
n_followers: 4           # followers N: the agents of the group "follower"
formation: grid          # a name from cascade_env.core.formations.FORMATIONS
trajectory: straight     # the leader's path: straight, circle, lane_change, figure_eight
max_steps: null          # episode length; null: the episode-budget rule (60 s, 1200 steps of 0.05 s for N <= 4)
observe_plan: false      # observe the cascade controller's plan
team_reward: false       # every follower gets the fleet's mean reward
render: false            # evaluation videos of env 0 (true needs a logger that takes them: wandb, not csv)
render_size_px: 256      # their frames: one per step, all kept in memory by BenchMARL until logged
info_keys: [formation_error_m, in_formation, collided, success]  # logged as collection/follower/info/<key>
