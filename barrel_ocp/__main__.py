"""`python -m barrel_ocp`: the command line."""
from .cli import entry_point

entry_point()
