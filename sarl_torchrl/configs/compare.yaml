# sarl compare: every method x task x seed as resumable `sarl train` runs, then the figure + table.
command: compare
task: all                     # an env id, a list of them, or all (SARL-Bench)
methods: [sarl, dsrl, residual, icl_vlm, zero_shot]
seeds: [0, 1, 2]
out: outputs/compare
num_episodes: 100             # training episodes per learning run
jobs: 2                       # launcher=local: runs in parallel processes (one per core here)
launcher:                     # where each run's `sarl train` runs (sarl_torchrl/grid/launchers.py)
  name: local                 # local: `jobs` processes here | ray: tasks on a Ray cluster | slurm: Slurm jobs through submitit
  address: null               # ray: the cluster (host:port or ray://host:10001); null: RAY_ADDRESS, else a local cluster
  num_cpus: 1                 # ray: CPUs each run reserves
  max_retries: 3              # ray / slurm: a run lost with its node starts again (and resumes from its checkpoint)
  lock_wait_s: 120            # ray / slurm: how long a restarted run waits for a lost node's run.lock (an NFS lease)
  slurm:                      # submitit's parameters (slurm_* go to sbatch)
    executor: slurm           # slurm | local (submitit's local executor: no Slurm needed)
    folder: null              # submitit's job files; null: <out>/.submitit
    timeout_min: 240
    cpus_per_task: 1
    mem_gb: 8
    slurm_partition: null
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
