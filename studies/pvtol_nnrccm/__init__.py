"""The NNRCCM planar-quadrotor models (Sharma, Zhao, Hovakimyan): the restricted reader of their
checkpoint files (`loader.py`) and the importer into our `pvtol` checkpoints (`importer.py`,
formats `nnrccm-pvtol` and `nnrccm-pvtol-ccm`, registered in `plugin.py`)."""
