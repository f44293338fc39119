"""FMI packaging: the slaves' shared machinery (``slave``), the build (``build``, ``shim``,
``elfpatch``, ``container``) and the checks of built FMUs (``check``, ``battery``).

Importing this package imports nothing: ``slave`` runs inside the FMUs, the rest does not.
"""
