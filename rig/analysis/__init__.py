"""Analysis: signal functions on arrays, the rig tests' and road tests' tables, the table renderers."""
