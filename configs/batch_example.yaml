# A grid of runs for `pcslam batch` (docs/batch.md): every input, with every variant,
# for every seed, one run folder each and one table of them all.
#   pcslam batch configs/batch_example.yaml -o runs/batch_example
# Here: two worlds x two odometry inputs x two seeds = 8 runs of 20 robot seconds.
inputs:
  - office                      # shorthand for `world: office`
  - world: random
    duration: 10                # this input's own duration
  # A recorded dataset (relative paths are taken from this file's folder):
  # - dataset: ../runs/office/run.mcap
  # - dataset: ../../shared/data/carmen/fr079-corrected.log.gz
  #   name: fr079
  #   corrupt_odometry: true    # drift its corrected odometry, as --corrupt-odometry
  #   config: {slam.odometry: fused}
seeds: [0, 1]
duration: 20                    # robot seconds of a world; leave out for the whole route
config: null                    # a base config file of every run (`pcslam config dump`)
variants:                       # named sets of overrides (dotted keys or sections)
  wheels: {slam.odometry: wheels}
  fused: {slam.odometry: fused}
# grid:                         # or every combination of values (with every variant)
#   slam.association: [nn, jcbb]
retries: 1                      # a failed run is tried again once (not for bad input)
