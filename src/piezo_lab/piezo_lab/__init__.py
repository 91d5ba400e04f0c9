"""The piezo-lab tooling: experiments, engines over the node graph, report, bench, faults."""
