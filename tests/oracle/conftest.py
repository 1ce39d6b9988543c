"""Makes the exact oracle (_exact.py, beside this file) importable by the tests here.

The oracle is deliberately not part of the zihdesign package: it is a second, independent
implementation of the theorem conditions that exists only to check the first one.
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
