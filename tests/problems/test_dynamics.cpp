// Placeholder until the dynamics helper writes the real tests.
#include <gtest/gtest.h>
TEST(Placeholder, Pending) { GTEST_SKIP() << "pending"; }
