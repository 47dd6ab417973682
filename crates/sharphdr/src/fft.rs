//! Real 2-D FFTs with plans made once per padded size.
