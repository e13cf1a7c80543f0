"""The rig check (``daq check``): a guided procedure, its limits and its certificate
(``docs/rig-check.md``)."""
