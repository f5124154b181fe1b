"""``python -m nmbake.batch --worker CHAIN``: a batch worker (started by the batch itself)."""

import sys

from nmbake.processes import import_numpy_without_blas_threads

import_numpy_without_blas_threads()  # as a command does: the worker runs commands' steps

from nmbake.batch.worker import main  # noqa: E402

if len(sys.argv) == 3 and sys.argv[1] == "--worker":
    main(sys.argv[2])
else:
    sys.exit("usage: python -m nmbake.batch --worker MODULE:CHAIN  (started by `nmbake batch`)")
