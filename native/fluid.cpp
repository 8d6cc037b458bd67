#include "fluid.h"
