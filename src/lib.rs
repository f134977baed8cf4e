//! granflow: discrete-element simulation of dense granular chute flows.
