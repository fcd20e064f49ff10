"""One module per `objdepth` sub-command group; each exposes `register(subparsers)`.

The modules only parse arguments and call into the layers; `objdepth_ros.cli` lists them.
"""
