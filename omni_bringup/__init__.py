"""The `omni` command: launch the node graph, fly, record and replay bags, plot, set parameters, bench."""
