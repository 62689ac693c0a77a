# The environment as the paper (and DReCon) set it, for comparison with the default recipe:
# absolute PD targets, DReCon's observation, the clips' own heights, the 1 m head distance.
motor: absolute
observation: drecon
ground_reference: false
max_head_distance: 1.0
