"""The FMUs' runtime side, what runs inside a pythonfmu FMU: the interface table of each
FMU (:mod:`~racfmu.fmi.interface`), the adapter base class (:mod:`~racfmu.fmi.slave`) and
the three slaves (``slaves/``), thin adapters over :mod:`racfmu.runtime`.

Importing this package imports nothing. What writes FMUs is :mod:`racfmu.export`; the
battery for anybody's FMUs is :mod:`racfmu.battery`.
"""
