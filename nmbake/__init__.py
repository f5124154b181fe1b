"""nmbake: a command-line normal-map baker.

The core modules (``encoding``, ``kernels``, ``heightmap``, ``mesh``, ``tangents``) take arrays
and keyword options and return arrays; only ``nmbake.io`` touches files and only ``nmbake.cli``
talks to the terminal.
"""

__version__ = "0.1.0"
