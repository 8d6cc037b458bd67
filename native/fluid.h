/// @file fluid.h
/// @brief Stam stable-fluids wind solver (paper 4, [Sta99]). Filled in by the wind issue.
#pragma once
#include "wind.h"
