"""Training of neural RCCMs / CCMs and their controllers, built on `rccm_verify`."""

__all__: list[str] = []
