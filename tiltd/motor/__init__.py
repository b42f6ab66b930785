"""The motor layer: firmware profiles, the CAN codec, the batched bus, motor state, the clock it runs on."""
