#include "stages/extract_quads.h"

#include <gtest/gtest.h>
