//! The joint estimation of kernels, sharp radiance and response (paper 3.2-3.6).
