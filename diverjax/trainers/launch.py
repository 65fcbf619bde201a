"""Where sweep jobs run: here, one after another (``local``), or as a Slurm job
array through submitit (``slurm``).

Each job is ``fn(sweep_json, job, out)`` (the sweep's ``run_job``) with picklable arguments,
so a submitit worker on another host runs exactly what the local launcher
runs; results land in the shared OUT directory and the submitting process
summarises them when the array has finished. ``slurm.executor=local`` swaps
in submitit's LocalExecutor (subprocesses on this machine, no cluster): the
tests use it.
"""
from __future__ import annotations

import os

from diverjax.configs import bank as CF


def run_jobs(fn, s, jobs, out: str, progress: bool = True) -> list:
  """Run ``fn(sweep_json, job, out, progress)`` for every job with ``s.launcher``."""
  if not jobs:
    return []
  sj = s.to_json_best_effort()
  if s.launcher == "local":
    return [fn(sj, j, out, progress) for j in jobs]
  return submit(fn, s, jobs, out)


def executor(s, out: str):
  """A submitit executor configured from ``s.slurm``."""
  import submitit
  sl = s.slurm
  folder = sl.folder or os.path.join(os.path.abspath(out), "slurm")
  if sl.executor == "local":
    ex = submitit.LocalExecutor(folder=folder)
    ex.update_parameters(timeout_min=int(sl.timeout_min))
    return ex
  if sl.executor != "slurm":
    raise CF.ConfigError(f"config.slurm.executor={sl.executor!r} must be slurm or local")
  ex = submitit.AutoExecutor(folder=folder, cluster="slurm")
  params = dict(timeout_min=int(sl.timeout_min), gpus_per_node=int(sl.gpus_per_node),
                cpus_per_task=int(sl.cpus_per_task), mem_gb=int(sl.mem_gb),
                nodes=int(sl.get("nodes", 1)), tasks_per_node=1,
                slurm_array_parallelism=int(sl.array_parallelism))
  if sl.partition:
    params["slurm_partition"] = sl.partition
  ex.update_parameters(**params)
  return ex


def submit(fn, s, jobs, out: str, wait: bool = True):
  """One array task per job; with wait, block until all finish and return
  their results (a failed task raises with its log path)."""
  ex = executor(s, out)
  sj = s.to_json_best_effort()
  with ex.batch():
    futures = [ex.submit(fn, sj, j, os.path.abspath(out), False) for j in jobs]
  print(f"submitted {len(futures)} sweep job(s): {', '.join(str(f.job_id) for f in futures)}; "
        f"logs in {os.path.dirname(str(futures[0].paths.stdout))}", flush=True)
  if not wait:
    return futures
  return [f.result() for f in futures]
