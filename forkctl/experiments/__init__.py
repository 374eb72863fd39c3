"""Studies built on the library: each one package over the public protocols."""
