# A training run: physanim_jax/train/config.py's TrainConfig, one group per section.
#   python experiments/train.py [group=option ...] [key=value ...]     (or: physanim train ...)
#   e.g. experiment=smoke ppo=small     env=drecon_residual     rig.path=my.bvh
defaults:
  - train_schema          # the dataclass: unknown keys and wrong types are errors
  - rig: cmu_walk
  - ragdoll: default
  - env: drecon
  - ppo: default
  - experiment: default
  - _self_

hydra:
  job:
    config:
      override_dirname:
        # Display-only settings (and the budgets, time and steps, so a larger one continues the run) do not make a new run folder.
        exclude_keys: [experiment.progress, experiment.tensorboard, experiment.plot, experiment.resume, experiment.time_budget_minutes, experiment.total_env_steps, env.physics_threads]
  run:
    # The same command resumes the same run (set experiment.resume=false to refuse); the folder's
    # name is the overrides with paths as file stems, one level deep, shortened past 120 characters;
    # runs/<name>/latest links the last one started (physanim_jax/app.py: run_name, claim_run_folder).
    dir: runs/${experiment.name}/${run_name:${hydra:job.override_dirname},runs/${experiment.name}}
  sweep:
    dir: runs/${experiment.name}/multirun
    subdir: ${run_name:${hydra:job.override_dirname},runs/${experiment.name}/multirun}
  job_logging:
    loggers:
      absl:   # orbax's per-save INFO lines and its read-only notices on resume
        level: ERROR
      jax:    # "Unable to initialize backend 'tpu'" on every machine without one
        level: WARNING
