"""eif-exec: kernel (core), plan domain, runtime (executor, store, recorder), cell, app."""

__version__ = "0.1.0"
