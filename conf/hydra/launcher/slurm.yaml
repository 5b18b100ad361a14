# dmap-evaluate on a SLURM cluster through hydra-submitit-launcher (pip install 'dmap[cluster]'):
# each job of a multirun (one per shard, experiment, ...) becomes a task of one SLURM job array.
#   dmap-evaluate -m hydra/launcher=slurm hydra.launcher.partition=cpu data=/shared/test_data \
#     output_dir=/shared/results/main split=all shard='range(0,32)' num_shards=32
# The last shard to finish writes the tables. Settings: hydra_plugins.hydra_submitit_launcher.config
# (SlurmQueueConf); anything else sbatch takes goes into additional_parameters.
defaults:
  - submitit_slurm

# minutes per task: a shard of n garments takes about n * 30 s with the defaults on 2 cores
timeout_min: 240
# dmap's stages use a few threads each; the default reconstruction peaks near 1.1 GiB
cpus_per_task: 2
mem_gb: 8
tasks_per_node: 1
nodes: 1
# at most this many tasks of the array run at once
array_parallelism: 64
# submitit's own logs and pickles, beside the sweep's folders
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
