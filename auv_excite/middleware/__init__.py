"""The trial as a loop of Zenoh nodes: the wire contract, session configuration, MCAP
recording and rerun review, the nodes, offline replay and the trial launcher."""
