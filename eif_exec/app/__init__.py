"""The application wing: the ``eif-exec`` command lines, on top of everything else."""
