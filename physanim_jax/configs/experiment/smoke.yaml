# A short run (about 2 minutes on 2 CPU cores) that ends in a checkpoint and a plot.
name: smoke
total_env_steps: 200000
checkpoint_every: 20
