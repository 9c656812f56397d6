"""A toy error source, registered through the registry alone (tests/test_parameters.py).

``dl``: an extra length of each driven arm, in mm (it adds to the effective quantity ``c``).
deltacomp imports this module while it is imported itself when ``DELTACOMP_PLUGINS`` names it.
"""

from deltacomp.parameters import ErrorSource, register_source

register_source(ErrorSource("dl", "mm", True, "c", "toy: extra driven-arm length", 0.01))
