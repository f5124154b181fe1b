"""Many chains at once: jobs from a manifest or a glob, run in supervised worker processes.

A *job* is one chain in the words of the command line (``height2normal h.png -o n.png
validate``), run in a folder (``cwd``). The batch does not know the command line: its caller
passes a :class:`Chain` that reads and runs the words (the CLI passes
:class:`nmbake.cli.batch.ClickChain`). One module per concern:

- :mod:`~nmbake.batch.manifest`: manifests, globs, :func:`plan` (every job checked up front);
- :mod:`~nmbake.batch.state`: the hashes beside outputs that let a rerun skip current jobs;
- :mod:`~nmbake.batch.worker`: the worker process, :func:`run_words` (one job in-process);
- :mod:`~nmbake.batch.supervisor`: starting, stopping and reaping worker processes;
- :mod:`~nmbake.batch.local` and :mod:`~nmbake.batch.dask_runner`: the two runners;
- :mod:`~nmbake.batch.run`: :func:`run_batch`; :mod:`~nmbake.batch.summary`: its result.

``docs/batch.md`` describes the behaviour (skipping, isolation, interruption, exit codes).
"""

from nmbake.batch.chain import Chain, ChainExit, chain_ref, load_chain
from nmbake.batch.dask_runner import run_job_isolated
from nmbake.batch.manifest import (
    PLACEHOLDERS,
    Job,
    expand_template,
    job_key,
    jobs_from_glob,
    load_manifest,
    plan,
)
from nmbake.batch.run import Callback, default_jobs, run_batch
from nmbake.batch.state import STATE_NAME, State, remove_temporaries
from nmbake.batch.summary import Outcome, Summary
from nmbake.batch.supervisor import GRACE_S, Slot
from nmbake.batch.worker import run_words

__all__ = [
    "GRACE_S", "PLACEHOLDERS", "STATE_NAME", "Callback", "Chain", "ChainExit", "Job", "Outcome",
    "Slot", "State", "Summary", "chain_ref", "default_jobs", "expand_template", "job_key",
    "jobs_from_glob", "load_chain", "load_manifest", "plan", "remove_temporaries",
    "run_batch", "run_job_isolated", "run_words",
]
