#pragma once
// Allocation counters of the test binaries that link tests/support/allocation_counter.cpp.

namespace trajcal::test {

// False under AddressSanitizer (it owns the allocator): no-allocation tests then skip.
bool allocation_counting_enabled();
// malloc-family counting (glibc only); operator new is always counted when enabled.
bool malloc_counting_enabled();
long operator_new_calls();
long malloc_calls();

}  // namespace trajcal::test
