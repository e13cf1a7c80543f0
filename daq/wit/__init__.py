"""The WT9011G4K's WIT protocol: units, frames, the resync scanner, the decoder, the host
commands and the register driver, one module each (``docs/architecture.md``)."""
