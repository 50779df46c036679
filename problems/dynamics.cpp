// Implemented with the observer issue (see dynamics.hpp).
#include "problems/dynamics.hpp"
