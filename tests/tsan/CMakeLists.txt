# The OpenMP paths under ThreadSanitizer (SPREADLAB_SANITIZE=thread builds only).
add_executable(tsan_omp_paths omp_paths.cpp ${SPREADLAB_SANITIZER_OPTIONS})
target_link_libraries(tsan_omp_paths PRIVATE spreadlab_dem spreadlab_xray)
find_library(SPREADLAB_ARCHER archer PATHS /usr/lib/llvm-14/lib)
add_test(NAME tsan_omp_paths COMMAND tsan_omp_paths)
if(SPREADLAB_ARCHER)
  set_tests_properties(tsan_omp_paths PROPERTIES ENVIRONMENT "OMP_TOOL_LIBRARIES=${SPREADLAB_ARCHER}")
endif()
