"""The `blimp` command (main) and its sub-commands, above the nodes: launching a deployment (launcher,
simrun), the operator's link and status, replay, report, identify, graph, doctor, recover, the live
view, and the graph in one process (inprocess)."""
