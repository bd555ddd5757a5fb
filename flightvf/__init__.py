"""flightvf: the safe vector field of Nunes, Gonçalves and Pimenta in n dimensions.

The mathematics lives here as pure numpy functions; see ``docs/ARCHITECTURE.md``
for the package map and ``../shared/spec/fields.md`` for the contract.
"""

__version__ = "0.1.0"
