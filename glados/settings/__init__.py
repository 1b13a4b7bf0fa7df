"""What a build is asked to do: the config (``config``), its presets and files (``files``),
the settings of one fit (``fit``) and the helper that gives each setting its meaning
(``fields``, read by ``glados --help-settings``). Nothing here imports torch.
"""
