# sarl compare: every method x task x seed as resumable `sarl train` runs, then the figure + table.
command: compare
task: all                     # an env id, a list of them, or all (SARL-Bench)
methods: [sarl, dsrl, residual, icl_vlm, zero_shot]
seeds: [0, 1, 2]
out: outputs/compare
num_episodes: 100             # training episodes per learning run
jobs: 2                       # runs in parallel processes (one per core here)
start_until_min: null         # no run starts later than this many minutes after the compare (a held machine's limit); null: no limit
threads: 1                    # torch threads per run
video_seed: 0                 # runs of this seed record an eval video
env:
  imports: []                 # a user's task modules, imported here and by every run
  num_workers: 1              # env worker processes per run (with jobs=1 on a 2-core machine)
protocol: grid                # every run gets +experiment=<protocol> (configs/experiment/<protocol>.yaml; grid: the published one); null: none
common:                       # overrides every run gets, after the experiment's
  - train.num_episodes=${num_episodes}
overrides:                    # per method, e.g. overrides.dsrl='[outer_policy.noise_mode=full]'
  sarl: []
  dsrl: []
  residual: []
  icl_vlm: []
  zero_shot: []
table_episodes: [25, 50, 75, 100]
ceiling: docs/results/premise/prompt_oracle-flow   # prompt-oracle runs (make premise) drawn per panel; null: none
dry_run: false                # print the runs it would start, start none
aggregate_only: false         # only rebuild figure/table from the runs on disk
