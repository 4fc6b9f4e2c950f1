"""One vehicle's own process (`flotilla vehicle`): what runs on board, with no plant that
sees the fleet. `vehicle` is the interface a vehicle offers it, `simulated` and `replay`
two implementations, `process` the shell that puts it on the bus."""
