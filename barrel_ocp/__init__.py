"""barrel-ocp: an acausal CasADi model of a gun-barrel elevation axis."""
__version__ = "0.1.0"
