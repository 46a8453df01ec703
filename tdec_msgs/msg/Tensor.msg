# One named parameter tensor of a network, row-major float32.

# Parameter name as in the network's state dict (e.g. "layers.0.weight").
string name

# Shape; the product of its entries equals len(data).
uint32[] shape

# Values, row-major.
float32[] data
