"""Where a command's runs are trained: one after another in this process (`inline`), in
parallel processes on this machine (`local`), or as a Slurm job array (`slurm`).

Every executor trains a run through `common.train_run`, which records the attempt in the
run's job.json, calls the training loop and, when the run raises, records the failure once
(`RunFolder.mark_failed`). The local executor's processes and the Slurm jobs rebuild the run
from its spec with `common.run_spec`, so the three share every line between a spec and a
finished run folder.
"""

EXECUTORS = ("inline", "local", "slurm")
