#include "stages/cut.h"

#include <gtest/gtest.h>
