# A full run (physanim_jax/train/config.py: ExperimentConfig).
# Run name: Hydra's run folder is runs/<name>/<overrides>, so the same command resumes.
name: default
# Seeds everything: parameters, environments, minibatch shuffles.
seed: 0
# Environment (control) steps to train for, rounded up to whole iterations.
total_env_steps: 10000000
# Save a checkpoint every this many iterations (and always at the end).
checkpoint_every: 50
# Keep the last this many checkpoints.
keep_checkpoints: 3
# Write metrics every this many iterations.
log_every: 1
# Continue from the run folder's latest checkpoint when there is one.
resume: true
# Show a live progress bar (env-steps/s, time left).
progress: true
# Also write TensorBoard event files (metrics.jsonl and metrics.csv are always written).
tensorboard: true
# Write training_curves.png at the end of the run.
plot: true
# Call `jax.distributed.initialize()` first, for one run across several hosts (it detects SLURM,
# Open MPI and other cluster launchers); only process 0 logs and plots.
distributed: false
