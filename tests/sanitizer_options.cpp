// Built into every executable of a sanitizer build (SPREADLAB_SANITIZE): the sanitizers'
// defaults, so that a finding fails whatever ran it (ctest, a test's child spreadlab process,
// a fuzz target) without any environment, and the suppressions of leaks that are not ours.
// ASAN_OPTIONS, UBSAN_OPTIONS, LSAN_OPTIONS and TSAN_OPTIONS still override these.

extern "C" {

// Exit status 86 on any report: no test that expects a refusal (non-zero exit) can mistake a
// sanitizer's abort for one, and the tests' helper fails on it by name (tests/cli_helpers.h).
const char* __asan_default_options() {
  return "exitcode=86:detect_leaks=1:strict_string_checks=1:detect_stack_use_after_return=1:"
         "check_initialization_order=1:strict_init_order=1";
}
const char* __ubsan_default_options() { return "print_stacktrace=1:halt_on_error=1:exitcode=86"; }
const char* __lsan_default_options() { return "print_suppressions=0"; }
const char* __tsan_default_options() {
  return "exitcode=86:halt_on_error=1:second_deadlock_stack=1";
}

// ThreadSanitizer: glibc's lgamma writes the global signgam, and libstdc++'s
// poisson_distribution calls it when built — in xray/synth.cpp once per pixel inside an OpenMP
// loop. Nothing reads signgam (a race on a value no one uses); replacing the distribution would
// change every synthetic frame's bits, so it is suppressed by name here, and only here.
const char* __tsan_default_suppressions() { return "race:lgamma\n"; }

// Leaks inside libraries, not of our allocations: FFTW's planner (wisdom) and Open MPI's
// start-up, one-time state nobody frees at exit; xraylib's formula parser, which loses its
// buffers when it refuses a formula (its result is freed by our code, and null then). Our own
// allocations are never suppressed.
const char* __lsan_default_suppressions() {
  return "leak:libfftw3\n"
         "leak:libmpi\n"
         "leak:libopen-pal\n"
         "leak:libopen-rte\n"
         "leak:libpmix\n"
         "leak:libhwloc\n"
         "leak:libevent\n"
         "leak:libxrl\n";
}
}
