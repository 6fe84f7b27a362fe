#include "pipeline/report.h"

#include <H5Cpp.h>
#include <sys/wait.h>
#include <unistd.h>

#include <csignal>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iterator>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <sstream>

#include "layer/depth_map.h"
#include "layer/error.h"
#include "layer/hdf5_util.h"
#include "pipeline/cli.h"
#include "pipeline/config.h"
#include "pipeline/run_record.h"

namespace spreadlab::pipeline {

namespace fs = std::filesystem;

namespace {

std::string G(double v) {
  if (!std::isfinite(v)) return "NaN";
  char b[40];
  std::snprintf(b, sizeof b, "%.9g", v);
  return b;
}

double Num(const nlohmann::json& j) {
  return j.is_number() ? j.get<double>() : std::numeric_limits<double>::quiet_NaN();
}

std::string Html(const std::string& s) {
  std::string o;
  for (char c : s) {
    if (c == '<')
      o += "&lt;";
    else if (c == '>')
      o += "&gt;";
    else if (c == '&')
      o += "&amp;";
    else
      o += c;
  }
  return o;
}

std::vector<double> ReadColumn(H5::H5File& f, const std::string& name) {
  H5::DataSet d = f.openDataSet(name);
  hsize_t n = 0;
  d.getSpace().getSimpleExtentDims(&n);
  std::vector<double> v(n);
  if (n) d.read(v.data(), H5::PredType::NATIVE_DOUBLE);
  return v;
}

// A depth map as a gnuplot matrix (x, y in mm at pixel centres; NaN where masked).
std::string MapData(const layer::DepthMap& m) {
  std::string o;
  for (int y = 0; y < m.ny; ++y) {
    for (int x = 0; x < m.nx; ++x) {
      const std::size_t i = static_cast<std::size_t>(y) * m.nx + x;
      o += G((x + 0.5) * m.pixel_um / 1000) + " " + G((y + 0.5) * m.pixel_um / 1000) + " " +
           (m.mask[i] ? G(m.depth_um[i]) : std::string("NaN")) + "\n";
    }
    o += "\n";
  }
  return o;
}

double Percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const std::size_t i = static_cast<std::size_t>(q * static_cast<double>(v.size() - 1) + 0.5);
  return v[std::min(i, v.size() - 1)];
}

struct Gnuplot {
  fs::path dir;
  std::string script;
  void Picture(const std::string& png, int w, int h, const std::string& body) {
    script += "reset\nset terminal pngcairo size " + std::to_string(w) + "," + std::to_string(h) +
              " font 'sans,10' noenhanced\nset output '" + (dir / png).string() + "'\n" + body +
              "\nunset output\n";
  }
  void Run() {
    const fs::path gp = dir / "plots.gp", log = dir / "gnuplot.log";
    WriteTextFile(gp, script);
    const std::string cmd = "gnuplot '" + gp.string() + "' > '" + log.string() + "' 2>&1";
    const int rc = std::system(cmd.c_str());
    if (InterruptRequested() || (WIFSIGNALED(rc) && WTERMSIG(rc) == SIGINT)) throw Interrupted();
    if (rc != 0) {
      throw std::runtime_error("report: gnuplot failed (exit " +
                               std::to_string(WIFEXITED(rc) ? WEXITSTATUS(rc) : rc) +
                               "): " + ReadTextFile(log).substr(0, 600) +
                               " (is gnuplot installed? scripts/setup.sh installs it)");
    }
  }
};

}  // namespace

void SortStages(std::vector<ReportStage>& stages) {
  auto rank = [](const std::string& n) {
    int r = 0;
    for (const char* p : {"demo-layers", "frames:", "beam", "invert:", "stats", "sweep",
                          "calibrate", "validate", "report"}) {
      if (n.rfind(p, 0) == 0) return r;
      ++r;
    }
    return r;
  };
  std::stable_sort(stages.begin(), stages.end(), [&](const ReportStage& a, const ReportStage& b) {
    const int ra = rank(a.name), rb = rank(b.name);
    return ra != rb ? ra < rb : a.name < b.name;
  });
}

nlohmann::json ReportInputs::ToJson() const {
  auto list = [](const std::vector<std::pair<std::string, fs::path>>& v) {
    nlohmann::json a = nlohmann::json::array();
    for (const auto& [n, p] : v) a.push_back({{"name", n}, {"path", p.string()}});
    return a;
  };
  return {{"stats", {{"path", stats.string()}}},
          {"sweep", {{"path", sweep.string()}}},
          {"calibration", {{"path", calibration.string()}}},
          {"validation", {{"path", validation.string()}}},
          {"measured", list(measured)},
          {"simulated", list(simulated)},
          {"spread", list(spread)}};
}

std::vector<std::pair<std::string, std::string>> WriteReport(const ReportInputs& in,
                                                             const fs::path& out_dir) {
  if (in.measured.empty() || in.simulated.empty())
    throw InputError("report: needs measured and simulated layers");
  // Everything is drawn in a staging folder and moved into `out_dir` only when whole (a
  // rename: files hard-linked from the cache are replaced, never written through).
  fs::create_directories(out_dir);
  const fs::path dir = out_dir / (".report-" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  struct Cleanup {
    fs::path p;
    ~Cleanup() {
      std::error_code ec;
      fs::remove_all(p, ec);
    }
  } cleanup{dir};
  const fs::path work = dir / "data";
  fs::create_directories(work);
  const nlohmann::json stats = nlohmann::json::parse(ReadTextFile(in.stats));
  const nlohmann::json calib = nlohmann::json::parse(ReadTextFile(in.calibration));
  const nlohmann::json val = nlohmann::json::parse(ReadTextFile(in.validation));
  const nlohmann::json& vc = val["conditions"].at(0);
  Gnuplot gp{dir, ""};
  std::vector<std::pair<std::string, std::string>> pictures;  // file, caption

  // 1. Depth maps, measured and simulated, on one colour scale.
  {
    const layer::DepthMap m = layer::ReadDepthMap(in.measured.front().second.string());
    const layer::DepthMap s = layer::ReadDepthMap(in.simulated.front().second.string());
    std::vector<double> all;
    for (const layer::DepthMap* d : {&m, &s})
      for (std::size_t i = 0; i < d->depth_um.size(); ++i)
        if (d->mask[i]) all.push_back(d->depth_um[i]);
    const double lo = Percentile(all, 0.01), hi = std::max(Percentile(all, 0.99), lo + 1e-3);
    WriteTextFile(work / "measured.dat", MapData(m));
    WriteTextFile(work / "simulated.dat", MapData(s));
    const double w_mm = std::max(m.nx * m.pixel_um, s.nx * s.pixel_um) / 1000;
    const double h_mm = std::max(m.ny * m.pixel_um, s.ny * s.pixel_um) / 1000;
    std::string b =
        "set palette defined (0 '#440154', 0.25 '#3b528b', 0.5 '#21918c', 0.75 '#5ec962', 1 "
        "'#fde725')\nset cbrange [" +
        G(lo) + ":" + G(hi) +
        "]\nset cblabel 'effective depth, µm'\nset xlabel 'x (spreading), mm'\n"
        "set ylabel 'y, mm'\nset size ratio -1\nset xrange [0:" +
        G(w_mm) + "]\nset yrange [0:" + G(h_mm) + "]\nset multiplot layout 2,1\n";
    b += "set title 'measured: " + in.measured.front().first + "'\nplot '" +
         (work / "measured.dat").string() + "' using 1:2:3 with image notitle\n";
    b += "set title 'simulated at γ̂: " + in.simulated.front().first + "'\nplot '" +
         (work / "simulated.dat").string() + "' using 1:2:3 with image notitle\nunset multiplot";
    gp.Picture("maps.png", 900, 640, b);
    pictures.push_back({"maps.png",
                        "Effective depth, measured (top) and simulated at γ̂ "
                        "(bottom), one colour scale (1st–99th percentile); blank: "
                        "masked."});
  }
  // 2. CDFs.
  {
    const nlohmann::json& c = vc["cdf"];
    std::string d;
    for (std::size_t g = 0; g < c["depth_um"].size(); ++g) {
      d += G(Num(c["depth_um"][g])) + " " + G(Num(c["measured_p"][g])) + " " +
           G(Num(c["measured_lo"][g])) + " " + G(Num(c["measured_hi"][g])) + " " +
           G(Num(c["simulated_p"][g])) + "\n";
    }
    WriteTextFile(work / "cdf.dat", d);
    const std::string f = (work / "cdf.dat").string();
    gp.Picture("cdf.png", 760, 480,
               "set xlabel 'effective depth, µm'\nset ylabel 'fraction of pixels ≤ depth'\n"
               "set yrange [0:1]\nset key bottom right\nset grid\nplot '" +
                   f + "' using 1:3:4 with filledcurves lc rgb '#bcd4ee' title 'measured ±3σ', '" +
                   f + "' using 1:2 with lines lw 2 lc rgb '#1f4e99' title 'measured mean', '" + f +
                   "' using 1:5 with lines lw 2 dt 2 lc rgb '#c0392b' title 'simulated at γ̂'");
    pictures.push_back({"cdf.png",
                        "Cumulative distribution of the effective depth: the measured "
                        "layers' mean with its ±3σ band (across layers), and the "
                        "simulated layers at γ̂ with the measured noise added."});
  }
  // 3. PSDs.
  {
    const nlohmann::json& p = vc["psd"];
    if (!p["comparable"].get<bool>()) {
      throw InputError(
          "report: the measured and simulated PSDs are on different grids (layers of another "
          "size than the scene's build area); give layers of the scene's size");
    }
    std::string d;
    for (std::size_t b = 0; b < p["k_lo_per_mm"].size(); ++b) {
      const double k = 0.5 * (Num(p["k_lo_per_mm"][b]) + Num(p["k_hi_per_mm"][b]));
      d += G(k);
      for (const char* s : {"spreading", "transverse"}) {
        d += " " + G(Num(p[s]["measured"][b])) + " " + G(Num(p[s]["measured_se"][b])) + " " +
             G(Num(p[s]["simulated"][b]));
      }
      d += "\n";
    }
    WriteTextFile(work / "psd.dat", d);
    const std::string f = (work / "psd.dat").string();
    std::string b =
        "set xlabel 'wave number k, cycles/mm'\nset ylabel 'band variance, µm²'\nset grid\n"
        "set logscale y\nset key top right\nset multiplot layout 1,2\n";
    b += "set title 'spreading sector'\nplot '" + f +
         "' using 1:($2>0?$2:1/0):3 with yerrorbars pt 7 lc rgb '#1f4e99' title 'measured', '" + f +
         "' using 1:($4>0?$4:1/0) with linespoints lc rgb '#c0392b' title 'simulated'\n";
    b += "set title 'transverse sector'\nplot '" + f +
         "' using 1:($5>0?$5:1/0):6 with yerrorbars pt 7 lc rgb '#1f4e99' title 'measured', '" + f +
         "' using 1:($7>0?$7:1/0) with linespoints lc rgb '#c0392b' title 'simulated'\n"
         "unset multiplot";
    gp.Picture("psd.png", 1000, 440, b);
    pictures.push_back({"psd.png",
                        "Power spectral density (band variances) in the spreading and "
                        "transverse sectors; measured with the standard error of "
                        "their mean, simulated at γ̂ with the measured noise."});
  }
  // 4. Response curves with the measured band and the calibrated interval.
  double lo95 = std::nan(""), hi95 = std::nan("");
  for (const nlohmann::json& i : calib["intervals"])
    if (std::abs(Num(i["level"]) - 0.95) < 1e-6) {
      lo95 = Num(i["lo_mj_m2"]);
      hi95 = Num(i["hi_mj_m2"]);
    }
  {
    const nlohmann::json& cond = calib["conditions"].at(0);
    const nlohmann::json& target = calib["targets"].at(0);
    std::string b =
        "set logscale x\nset xlabel 'surface energy γ, mJ/m²'\nset grid\nset key top left\n"
        "set multiplot layout 1,2\n";
    for (std::size_t s = 0; s < cond["statistics"].size() && s < 2; ++s) {
      const nlohmann::json& st = cond["statistics"][s];
      std::string d;
      for (const nlohmann::json& pt : st["points"]) {
        d += G(Num(pt["gamma_mj_m2"])) + " " + G(Num(pt["mean"])) + " " + G(Num(pt["model"])) +
             " " + G(Num(pt["model_sd"])) + "\n";
      }
      const std::string f = (work / ("response" + std::to_string(s) + ".dat")).string();
      WriteTextFile(f, d);
      const double t = Num(target["target"][s]);
      const double sd = std::sqrt(Num(target["covariance"][s][s]));
      const std::string name = st["name"].get<std::string>();
      b += "set title '" + name + "'\nset ylabel '" +
           (name == "mean_um" ? std::string("mean depth, µm") : std::string("variance, µm²")) +
           "'\nunset object\n";
      if (std::isfinite(lo95) && std::isfinite(hi95)) {
        b += "set object 1 rect from " + G(lo95) + ", graph 0 to " + G(hi95) +
             ", graph 1 fc rgb '#f6e3b4' fs solid 0.6 noborder behind\n";
      }
      b +=
          "plot " + G(t - 2 * sd) + " with lines dt 2 lc rgb '#1f4e99' title 'measured ±2σ', " +
          G(t + 2 * sd) + " with lines dt 2 lc rgb '#1f4e99' notitle, " + G(t) +
          " with lines lc rgb '#1f4e99' title 'measured', '" + f +
          "' using 1:3:($3-2*$4):($3+2*$4) with yerrorlines lc rgb '#c0392b' title 'model ±2σ', '" +
          f + "' using 1:2 with points pt 7 lc rgb 'black' title 'DEM runs (mean)'\n";
    }
    b += "unset multiplot";
    gp.Picture("response.png", 1000, 440, b);
    pictures.push_back({"response.png",
                        "Response of the simulated mean depth and variance (noise-free) to γ: "
                        "the DEM runs, the fitted model ±2σ, the measured target ±2σ "
                        "(noise subtracted from the variance), and the calibrated 95 % interval "
                        "(shaded)."});
  }
  // 5. The tool force over time (the first validation run).
  {
    if (in.spread.empty()) throw InputError("report: no spread file (tool force) among the inputs");
    std::vector<double> t, fx, fz;
    try {
      H5::H5File f = h5::OpenForRead(in.spread[0].second);
      t = ReadColumn(f, "/tool/time_s");
      fx = ReadColumn(f, "/tool/force_x_n");
      fz = ReadColumn(f, "/tool/force_z_n");
    } catch (const H5::Exception& e) {
      throw InputError(
          "report: " + in.spread[0].second.string() +
          " has no tool force (/tool/time_s, force_x_n, force_z_n): " + e.getDetailMsg());
    }
    if (t.empty())
      throw InputError("report: " + in.spread[0].second.string() + " has no tool force");
    std::string d;
    for (std::size_t i = 0; i < t.size(); ++i)
      d += G(t[i] * 1e3) + " " + G(fx[i] * 1e6) + " " + G(fz[i] * 1e6) + "\n";
    WriteTextFile(work / "force.dat", d);
    const std::string fname = (work / "force.dat").string();
    gp.Picture("force.png", 760, 420,
               "set xlabel 'time, ms'\nset ylabel 'force on the tool, µN'\nset grid\nplot '" +
                   fname +
                   "' using 1:2 with lines lc rgb '#1f4e99' title 'along x (spreading)', '" +
                   fname + "' using 1:3 with lines lc rgb '#c0392b' title 'along z (vertical)'");
    pictures.push_back({"force.png",
                        "Force of the powder on the tool over time, in the "
                        "validation run " +
                            in.spread[0].first + "."});
  }
  gp.Run();
  for (const auto& [png, caption] : pictures) {
    const fs::path p = dir / png;
    std::error_code ec;
    if (!fs::is_regular_file(p, ec) || fs::file_size(p, ec) == 0 || cv::imread(p.string()).empty())
      throw std::runtime_error("report: picture " + png + " was not drawn; gnuplot said: " +
                               ReadTextFile(dir / "gnuplot.log").substr(0, 600));
  }
  fs::remove_all(work);
  fs::remove(dir / "plots.gp");
  fs::remove(dir / "gnuplot.log");

  // The page.
  std::ostringstream h;
  const double g = Num(calib["gamma_hat_mj_m2"]);
  h << "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\n"
    << "<title>spreadlab report</title>\n<style>body{font-family:sans-serif;max-width:1040px;"
       "margin:2em auto;color:#222}img{max-width:100%;display:block;margin:0.5em 0}"
       "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:3px 7px;"
       "text-align:left;font-size:90%}code{font-size:85%}figure{margin:1.5em 0}"
       "figcaption{font-size:90%;color:#444}</style>\n</head>\n<body>\n";
  h << "<h1>Calibrated surface energy</h1>\n<table>\n<tr><th>γ̂</th><td>" << G(g)
    << " mJ/m²</td></tr>\n";
  for (const nlohmann::json& i : calib["intervals"])
    h << "<tr><th>" << G(100 * Num(i["level"])) << " %</th><td>"
      << Html(i["text"].get<std::string>()) << "</td></tr>\n";
  for (const nlohmann::json& w : calib["warnings"])
    h << "<tr><th>warning</th><td>" << Html(w.get<std::string>()) << "</td></tr>\n";
  h << "</table>\n<h2>Validation at γ̂ (fresh beds, seeds";
  for (const nlohmann::json& s : val["seeds"]) h << " " << s.get<std::uint64_t>();
  h << ")</h2>\n<table>\n<tr><th>statistic</th><th>measured</th><th>simulated</th>"
       "<th>difference</th><th>σ</th><th>z</th></tr>\n";
  for (const char* k : {"mean_um", "variance_um2"}) {
    const nlohmann::json& c = vc[k];
    h << "<tr><td>" << k << "</td><td>" << G(Num(c["measured"])) << "</td><td>"
      << G(Num(c["simulated"])) << "</td><td>" << G(Num(c["difference"])) << "</td><td>"
      << G(Num(c["sigma"])) << "</td><td>" << G(Num(c["z"])) << "</td></tr>\n";
  }
  h << "<tr><td>CDF, max |Δp|</td><td colspan=\"3\">" << G(Num(vc["cdf"]["max_abs_difference"]))
    << "</td><td></td><td>" << G(Num(vc["cdf"]["max_abs_z"])) << " (max)</td></tr>\n";
  for (const char* s : {"spreading", "transverse"}) {
    const nlohmann::json& p = vc["psd"][s];
    h << "<tr><td>PSD " << s << ", χ² over bands</td><td colspan=\"3\">" << G(Num(p["chi2"]))
      << " over " << p["bands"].get<int>() << " bands</td><td></td><td></td></tr>\n";
  }
  h << "</table>\n<p>The measured variance is given less its inversion noise ("
    << G(Num(vc["noise_variance_um2"]))
    << " µm²), as the calibration compares it; σ combines the standard errors of both means "
       "over layers.</p>\n";
  h << "<p>Layers: " << stats["layers"].size() << " measured";
  h << "; simulated: " << in.simulated.size() << ".</p>\n";
  for (const auto& [png, caption] : pictures)
    h << "<figure><img src=\"" << png << "\" alt=\"" << png << "\"><figcaption>" << Html(caption)
      << "</figcaption></figure>\n";
  h << "<h2>Stages and runs</h2>\n<table>\n<tr><th>stage</th><th>computed by run</th>"
       "<th>key</th><th>files (SHA-256)</th></tr>\n";
  for (const ReportStage& s : in.stages) {
    h << "<tr><td>" << Html(s.name) << "</td><td>"
      << (s.run_id ? std::to_string(*s.run_id) : std::string("—")) << "</td><td><code>"
      << s.key.substr(0, 16) << "</code></td><td>";
    for (const ReportFile& f : s.files)
      h << Html(f.name) << " <code>" << f.sha256.substr(0, 16) << "</code><br>";
    h << "</td></tr>\n";
  }
  h << "</table>\n";
  // For headless checks: how many pictures loaded, and the page's height.
  h << "<script>window.addEventListener('load',function(){var i=document.images,n=0;"
       "for(var k=0;k<i.length;k++)if(i[k].complete&&i[k].naturalWidth>0)n++;"
       "document.body.setAttribute('data-images',i.length);"
       "document.body.setAttribute('data-images-loaded',n);"
       "document.body.setAttribute('data-height',document.documentElement.scrollHeight);});"
       "</script>\n</body></html>\n";
  WriteTextFile(dir / "report.html", h.str());
  std::vector<std::pair<std::string, std::string>> files = {{"report", "report.html"}};
  for (const auto& [png, caption] : pictures) files.push_back({"report:" + png, png});
  for (const auto& [role, name] : files) fs::rename(dir / name, out_dir / name);
  return files;
}

ReportInputs ReportInputsOfRun(db::Database& db, db::RunId run) {
  const std::optional<db::RunRow> r = db.GetRun(run);
  if (!r)
    throw InputError("report: no run " + std::to_string(run) + " (list them: spreadlab db runs)");
  if (r->command != "run" && r->command != "rerun")
    throw InputError("report: run " + std::to_string(run) + " is a '" + r->command +
                     "' run; a report is made of a `spreadlab run` (pipeline) run");
  ReportInputs in;
  for (const db::RunFile& f : db.ListRunFiles(run)) {
    const fs::path p = f.path;
    auto after = [&](const std::string& prefix) { return f.role.substr(prefix.size()); };
    if (f.direction == db::Direction::kOut) {
      if (f.role == "stats") in.stats = p;
      if (f.role == "sweep") in.sweep = p;
      if (f.role == "calibration") in.calibration = p;
      if (f.role == "validation") in.validation = p;
      if (f.role.rfind("depth_map:", 0) == 0) in.measured.push_back({after("depth_map:"), p});
      if (f.role.rfind("simulated:", 0) == 0) in.simulated.push_back({after("simulated:"), p});
      if (f.role.rfind("spread:", 0) == 0) in.spread.push_back({after("spread:"), p});
    } else if (f.role.rfind("depth_map:", 0) == 0) {
      in.measured.push_back({after("depth_map:"), p});
    }
  }
  if (in.calibration.empty() || in.validation.empty() || in.stats.empty())
    throw InputError("report: run " + std::to_string(run) +
                     " has no calibration or validation recorded (it did not finish: status " +
                     db::ToString(r->status) + ")");
  for (const fs::path& p : {in.stats, in.calibration, in.validation})
    if (!fs::exists(p))
      throw InputError("report: " + p.string() + " of run " + std::to_string(run) +
                       " is gone; rerun it (spreadlab rerun " + std::to_string(run) + ")");
  for (const db::RunStageRow& row : db.ListRunStages(run)) {
    ReportStage s;
    s.name = row.stage;
    s.key = row.key;
    s.run_id = row.created_run_id;
    if (row.files_json)
      for (const auto& f : nlohmann::json::parse(*row.files_json))
        s.files.push_back({f["role"].get<std::string>(), f["name"].get<std::string>(),
                           f["sha256"].get<std::string>()});
    if (s.name != "report") in.stages.push_back(s);
  }
  SortStages(in.stages);
  // The measured layers in the order of the run's statistics (the order of the pipeline file).
  const nlohmann::json stats = nlohmann::json::parse(ReadTextFile(in.stats));
  std::vector<std::pair<std::string, fs::path>> ordered;
  for (const nlohmann::json& l : stats["layers"])
    for (const auto& m : in.measured)
      if (m.first == l["file"].get<std::string>()) ordered.push_back(m);
  if (ordered.size() == in.measured.size()) in.measured = ordered;
  return in;
}

namespace {
struct ReportArgs {
  CommonOptions common;
  std::int64_t run = 0;
};
}  // namespace

void RegisterReportCommand(CLI::App& app) {
  auto a = std::make_shared<ReportArgs>();
  CLI::App* s = app.add_subcommand("report", "the HTML report of a `spreadlab run` run");
  AddCommonOptions(s, a->common, false);
  s->add_option("run", a->run, "run id (spreadlab db runs)")->required();
  s->callback([a] {
    if (a->common.output.empty()) throw InputError("report: give the output folder with -o dir/");
    db::Database db = db::Database::Open(a->common.db);
    const ReportInputs in = ReportInputsOfRun(db, a->run);
    const std::vector<std::pair<std::string, std::string>> files =
        WriteReport(in, fs::path(a->common.output));
    if (!a->common.quiet)
      std::printf("report of run %lld: %s (%zu pictures)\n", static_cast<long long>(a->run),
                  (fs::path(a->common.output) / "report.html").c_str(), files.size() - 1);
  });
}

}  // namespace spreadlab::pipeline
