"""Case studies built on the toolkit: a paper's benchmark, the emulation of its authors' code and
importers of their files. Each study reaches `python -m certify` through entry points
(`certify.plugins`); nothing in `rccm_verify`, `certify` or `synthesis` imports a study."""
