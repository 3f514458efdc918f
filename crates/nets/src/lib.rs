//! Hand-written multilayer perceptrons on ndarray: dense layers with batched forward and
//! backward passes, a diagonal Gaussian policy, value heads, Adam, a running observation
//! normaliser and a documented model file. (Being built.)
