# The OpenMP paths under ThreadSanitizer (SPREADLAB_SANITIZE=thread builds only).
add_executable(tsan_omp_paths omp_paths.cpp ${SPREADLAB_SANITIZER_OPTIONS})
target_link_libraries(tsan_omp_paths PRIVATE spreadlab_dem spreadlab_xray)
find_library(SPREADLAB_ARCHER archer PATHS /usr/lib/llvm-14/lib)
add_test(NAME tsan_omp_paths COMMAND tsan_omp_paths)
# The OpenMP runtime is not instrumented: its own thread start-up (a mutex initialised in a new
# worker, locked by the main thread) is otherwise reported now and then as a race in the
# interceptors it calls, as the runtime's warning says. Accesses from our code are all checked.
set(tsan_env "TSAN_OPTIONS=ignore_noninstrumented_modules=1")
if(SPREADLAB_ARCHER)
  list(APPEND tsan_env "OMP_TOOL_LIBRARIES=${SPREADLAB_ARCHER}")
endif()
set_tests_properties(tsan_omp_paths PROPERTIES ENVIRONMENT "${tsan_env}")
