#include "pipeline/case_runner.h"

#include <mpi.h>
#include <omp.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <deque>
#include <exception>
#include <map>
#include <memory>
#include <mutex>
#include <set>
#include <thread>

#include "layer/error.h"
#include "pipeline/config.h"

namespace spreadlab::pipeline {

namespace {
constexpr int kTagOutcome = 1;
}  // namespace

Mpi::Mpi() {
  if (!std::getenv("OMPI_COMM_WORLD_SIZE") && !std::getenv("PMIX_RANK")) return;
  int provided = 0;
  MPI_Init_thread(nullptr, nullptr, MPI_THREAD_SERIALIZED, &provided);
  on_ = true;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank_);
  MPI_Comm_size(MPI_COMM_WORLD, &size_);
  // Rank 0's recorder thread calls MPI while the main thread computes (never at once).
  if (provided < MPI_THREAD_SERIALIZED) {
    if (rank_ == 0) {
      std::fprintf(stderr,
                   "spreadlab: error: this MPI library does not support MPI_THREAD_SERIALIZED, "
                   "which spreadlab needs under mpirun; use Open MPI as packaged by Debian\n");
    }
    MPI_Abort(MPI_COMM_WORLD, 2);
  }
}

void Mpi::AbortOnError(const std::exception& e) const {
  if (!on_ || size_ < 2) return;
  std::fprintf(stderr, "spreadlab: error (rank %d): %s\n", rank_, e.what());
  std::fflush(stderr);
  MPI_Abort(MPI_COMM_WORLD, 1);
}

Mpi::~Mpi() {
  if (on_) MPI_Finalize();
}

void Mpi::SendString(const std::string& s, int to, int tag) const {
  MPI_Send(s.data(), static_cast<int>(s.size()), MPI_CHAR, to, tag, MPI_COMM_WORLD);
}

std::optional<std::string> Mpi::TryReceive(int tag) const {
  int flag = 0;
  MPI_Status st;
  MPI_Iprobe(MPI_ANY_SOURCE, tag, MPI_COMM_WORLD, &flag, &st);
  if (!flag) return std::nullopt;
  int n = 0;
  MPI_Get_count(&st, MPI_CHAR, &n);
  std::string s(static_cast<std::size_t>(n), '\0');
  MPI_Recv(s.data(), n, MPI_CHAR, st.MPI_SOURCE, tag, MPI_COMM_WORLD, MPI_STATUS_IGNORE);
  return s;
}

namespace {
// Waits for a request without spinning a core (Open MPI's blocking calls poll).
void SleepyWait(MPI_Request& req) {
  int done = 0;
  while (!done) {
    MPI_Test(&req, &done, MPI_STATUS_IGNORE);
    if (!done) std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
}
}  // namespace

std::vector<int> Mpi::Broadcast(std::vector<int> v) const {
  if (!on_) return v;
  long long n = static_cast<long long>(v.size());
  MPI_Request req;
  MPI_Ibcast(&n, 1, MPI_LONG_LONG, 0, MPI_COMM_WORLD, &req);
  SleepyWait(req);
  v.resize(static_cast<std::size_t>(n));
  if (n > 0) {
    MPI_Ibcast(v.data(), static_cast<int>(n), MPI_INT, 0, MPI_COMM_WORLD, &req);
    SleepyWait(req);
  }
  return v;
}

std::string Mpi::Broadcast(std::string s) const {
  if (!on_) return s;
  // Rank 0 may wait here a long time for the others (or they for it): poll, do not spin.
  long long n = static_cast<long long>(s.size());
  MPI_Request req;
  MPI_Ibcast(&n, 1, MPI_LONG_LONG, 0, MPI_COMM_WORLD, &req);
  SleepyWait(req);
  s.resize(static_cast<std::size_t>(n));
  if (n > 0) {
    MPI_Ibcast(s.data(), static_cast<int>(n), MPI_CHAR, 0, MPI_COMM_WORLD, &req);
    SleepyWait(req);
  }
  return s;
}

void Mpi::SleepyBarrier() const {
  if (!on_) return;
  MPI_Request req;
  MPI_Ibarrier(MPI_COMM_WORLD, &req);
  SleepyWait(req);
}

int Mpi::ThreadsPerRank(int requested) const {
  if (requested > 0) return requested;
  if (!on_) return omp_get_max_threads();
  const char* local = std::getenv("OMPI_COMM_WORLD_LOCAL_SIZE");
  const int ranks_here = local ? std::max(1, std::atoi(local)) : 1;
  const int cores = std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
  return std::max(1, cores / ranks_here);
}

CaseSpec MakeCaseSpec(const std::string& scene_file, std::vector<std::string> overrides,
                      std::string label, std::uint64_t seed) {
  CaseSpec c;
  c.scene_file = scene_file;
  c.overrides = std::move(overrides);
  c.label = std::move(label);
  c.seed = seed;
  c.config = LoadScene(scene_file, c.overrides);
  if (c.config.scene.kind != dem::SceneKind::kSpread) {
    throw InputError(scene_file + ": only spread scenes (scene.kind = \"spread\") make layers");
  }
  c.config_json = SceneToJson(c.config);
  c.sha = Sha256Hex(Canonical(c.config_json));
  return c;
}

CaseRunner::CaseRunner(const Mpi& mpi, const CommonOptions& common, RunRecorder* parent)
    : mpi_(mpi), common_(common), parent_(parent) {}

namespace {

// Computes case k into `dir`: the outcome as JSON, or the error.
nlohmann::json ComputeCase(const CaseSpec& c, int k, const std::filesystem::path& dir,
                           const std::filesystem::path& bed_dir) {
  try {
    const SpreadCaseOutcome o =
        ComputeSpreadCase(c.config, dir, bed_dir, c.config.snapshot,
                          [](const char*, double) { ThrowIfInterrupted(); });
    return {{"case", k}, {"ok", true}, {"outcome", o.ToJson()}};
  } catch (const Interrupted&) {
    throw;
  } catch (const std::exception& e) {
    return {{"case", k}, {"ok", false}, {"error", e.what()}};
  }
}

// A case done before, read back from its record; nullopt if its depth map is gone.
std::optional<CaseResult> ReadBack(db::Database& db, db::RunId run) {
  const std::optional<db::DemRunLayerRow> row = db.GetDemRunLayer(run);
  if (!row) return std::nullopt;
  const std::filesystem::path path = row->layer_path;
  if (!std::filesystem::exists(path)) return std::nullopt;
  CaseResult r;
  r.ok = true;
  r.skipped = true;
  r.run_id = run;
  try {
    RecordedLayer l;
    l.path = path;
    l.map = layer::ReadDepthMap(path);
    l.stats = layer::ComputeLayerStats(l.map);
    r.layer = std::move(l);
  } catch (const std::exception&) {
    return std::nullopt;
  }
  // As numbers of the JSON outcome: the count as a double, as a computed case's table has it.
  r.outcome = {{"deposited", static_cast<double>(row->deposited.value_or(0))},
               {"wall_s", row->wall_s}};
  return r;
}

}  // namespace

std::vector<CaseResult> CaseRunner::Run(const std::vector<CaseSpec>& cases,
                                        const std::function<void(const std::string&)>& log) {
  const std::filesystem::path bed_dir =
      common_.bed_dir.empty() ? BedCacheDir(common_.db) : std::filesystem::path(common_.bed_dir);
  std::vector<int> todo;
  std::vector<std::filesystem::path> dirs(cases.size());
  std::map<int, std::unique_ptr<RunRecorder>> child;
  std::vector<CaseResult> results(mpi_.rank() == 0 ? cases.size() : 0);
  if (mpi_.rank() == 0) {
    for (std::size_t k = 0; k < cases.size(); ++k) {
      std::optional<db::RunId> done =
          parent_->database().FindDoneRun("simulate", cases[k].sha, CodeVersion());
      if (done && common_.fresh && !(common_.fresh_after && *done > *common_.fresh_after))
        done.reset();
      if (done) {
        if (auto r = ReadBack(parent_->database(), *done)) {
          results[k] = std::move(*r);
          continue;
        }
      }
      todo.push_back(static_cast<int>(k));
      auto r = std::make_unique<RunRecorder>(
          common_.db, "simulate",
          nlohmann::json{{"case", cases[k].label}, {"argv", ArgvJson()["argv"]}},
          static_cast<std::int64_t>(cases[k].seed), parent_->id());
      r->SetConfig(cases[k].config_json);
      r->AddInput("scene", cases[k].scene_file);
      dirs[k] = common_.output.empty()
                    ? RunDir(r->id())
                    : std::filesystem::path(common_.output) / std::to_string(r->id());
      child[static_cast<int>(k)] = std::move(r);
    }
  }
  // Every rank learns the cases to run and their folders.
  if (mpi_.on()) {
    todo = mpi_.Broadcast(todo);
    std::vector<int> ids;
    for (int k : todo) ids.push_back(mpi_.rank() == 0 ? static_cast<int>(child[k]->id()) : 0);
    ids = mpi_.Broadcast(ids);
    for (std::size_t q = 0; q < todo.size(); ++q) {
      const auto k = static_cast<std::size_t>(todo[q]);
      dirs[k] = common_.output.empty()
                    ? RunDir(ids[q])
                    : std::filesystem::path(common_.output) / std::to_string(ids[q]);
    }
  }
  // The beds first, shared out over the ranks: one settling per distinct pile.
  {
    std::vector<int> first_of_bed;
    std::set<std::string> keys;
    for (int k : todo) {
      if (keys.insert(Canonical(BedKeyJson(cases[static_cast<std::size_t>(k)].config))).second)
        first_of_bed.push_back(k);
    }
    for (std::size_t b = 0; b < first_of_bed.size(); ++b) {
      if (static_cast<int>(b % static_cast<std::size_t>(mpi_.size())) != mpi_.rank()) continue;
      const CaseSpec& c = cases[static_cast<std::size_t>(first_of_bed[b])];
      const std::string key = Sha256Hex(Canonical(BedKeyJson(c.config)) + CodeVersion());
      const std::filesystem::path bed = bed_dir / ("bed-" + key.substr(0, 24) + ".h5");
      if (std::filesystem::exists(bed)) continue;
      if (log && mpi_.rank() == 0) log("preparing the bed for " + c.label);
      try {
        dem::PrepareBed(c.config.spread, c.config.dem, bed);
      } catch (const std::exception&) {
        // Reported by the cases that need it.
      }
    }
    mpi_.SleepyBarrier();
  }
  // Each rank computes its cases on this thread (one OpenMP thread pool per process: a second
  // pool would push libgomp into throttled, sleeping waits). On rank 0 a recorder thread
  // commits the outcomes as they come, its own and the other ranks' (the only thread that
  // calls MPI meanwhile; it runs no OpenMP work of its own).
  std::mutex mu;
  std::deque<nlohmann::json> local;
  auto compute_mine = [&] {
    for (std::size_t q = 0; q < todo.size(); ++q) {
      const int k = todo[q];
      if (static_cast<int>(q % static_cast<std::size_t>(mpi_.size())) != mpi_.rank()) continue;
      nlohmann::json r = ComputeCase(cases[static_cast<std::size_t>(k)], k,
                                     dirs[static_cast<std::size_t>(k)], bed_dir);
      if (mpi_.rank() == 0) {
        std::lock_guard<std::mutex> lock(mu);
        local.push_back(std::move(r));
      } else {
        mpi_.SendString(r.dump(), 0, kTagOutcome);
      }
    }
  };
  if (mpi_.rank() != 0) {
    compute_mine();
    mpi_.SleepyBarrier();
    return {};
  }
  std::size_t recorded = 0;
  std::exception_ptr recorder_error;
  const auto t0 = std::chrono::steady_clock::now();
  auto record_all = [&] {
    omp_set_num_threads(1);
    try {
      while (recorded < todo.size()) {
        std::optional<nlohmann::json> r;
        if (mpi_.on()) {
          if (auto s = mpi_.TryReceive(kTagOutcome)) r = nlohmann::json::parse(*s);
        }
        if (!r) {
          std::lock_guard<std::mutex> lock(mu);
          if (!local.empty()) {
            r = std::move(local.front());
            local.pop_front();
          }
        }
        if (!r) {
          if (InterruptRequested()) break;  // the computing thread stops too
          std::this_thread::sleep_for(std::chrono::milliseconds(20));
          continue;
        }
        const int k = (*r)["case"].get<int>();
        const CaseSpec& c = cases[static_cast<std::size_t>(k)];
        RunRecorder& rec = *child.at(k);
        CaseResult& res = results[static_cast<std::size_t>(k)];
        res.run_id = rec.id();
        if ((*r)["ok"].get<bool>()) {
          try {
            const SpreadCaseOutcome o = SpreadCaseOutcome::FromJson((*r)["outcome"]);
            res.layer = QueueSpreadCaseRecord(rec, c.config, o);
            rec.Done();
            res.ok = true;
            res.outcome = (*r)["outcome"];
          } catch (const std::exception& e) {
            rec.Fail(e.what());
            res.ok = false;
            res.layer.reset();
            res.error = e.what();
          }
        } else {
          res.error = (*r)["error"].get<std::string>();
          rec.Fail(res.error);
        }
        ++recorded;
        if (log) {
          const double el =
              std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
          std::string line;
          if (res.ok) {
            Appendf(line, "case %zu/%zu %s: run %lld done, mean %.3f µm (%.0f s)", recorded,
                    todo.size(), c.label.c_str(), static_cast<long long>(rec.id()),
                    res.layer->stats.moments.mean_um, el);
          } else {
            Appendf(line, "case %zu/%zu %s: run %lld FAILED: %s", recorded, todo.size(),
                    c.label.c_str(), static_cast<long long>(rec.id()), res.error.c_str());
          }
          log(line);
        }
      }
    } catch (...) {
      recorder_error = std::current_exception();
    }
  };
  {
    std::thread recorder(record_all);
    struct Join {
      std::thread& t;
      ~Join() {
        if (t.joinable()) t.join();
      }
    } join{recorder};
    compute_mine();
  }
  if (recorder_error) std::rethrow_exception(recorder_error);
  ThrowIfInterrupted();  // the recorder stopped early: the results are not all recorded
  mpi_.SleepyBarrier();
  return results;
}

}  // namespace spreadlab::pipeline
