"""The bus: a node and its chores over Zenoh (node), the in-process bus and the harness on it
(local_bus, harness), the recording (recording: Rerun, sample logs, the run directory) and the TLS
checks (certificates). The only layer that speaks Zenoh and Rerun."""
