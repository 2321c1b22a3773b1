"""The ``rig`` command: every sub-command's parser and handler, and one ``args -> config``."""
