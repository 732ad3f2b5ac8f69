# The default live pipeline. Each entry names a registered stage and its parameters
# (see `qtm-live stages` for the list and every parameter's default).
stages:
  - stage: passthrough
