# A short run (about 2 minutes on 2 CPU cores) that ends in a checkpoint and a plot.
# Run name: Hydra's run folder is runs/<name>/<overrides>, so the same command resumes.
name: smoke
# Seeds everything: parameters, environments, minibatch shuffles.
seed: 0
# Environment (control) steps to train for, rounded up to whole iterations.
total_env_steps: 200000
# Save a checkpoint every this many iterations (and always at the end).
checkpoint_every: 20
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
