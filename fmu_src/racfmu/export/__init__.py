"""The export: everything that writes an FMU, an SSP or the build around them.

- :mod:`~racfmu.export.build`: ``racfmu build`` (``make fmus``), the one place a build is put
  together (both FMU families, the SSPs, the container FMU, the C loop);
- :mod:`~racfmu.export.pythonfmus` and :mod:`~racfmu.export.native`: the two FMU families;
- :mod:`~racfmu.export.model_description`: the one modelDescription.xml writer;
- :mod:`~racfmu.export.toolchain`: the C compilers per platform;
  :mod:`~racfmu.export.shim`: the pythonfmu FMUs' own binary;
  :mod:`~racfmu.export.elfpatch`: the binaries' exit hooks;
- :mod:`~racfmu.export.docs` and :mod:`~racfmu.export.package_files`: each FMU's
  documentation, icon and licenses; :mod:`~racfmu.export.container`: ClosedLoop.fmu;
- :mod:`~racfmu.export.check`: ``make check``, compliance of what was written.
"""
