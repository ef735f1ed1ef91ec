#include "eval_cmd.h"

#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <nlohmann/json.hpp>
#include <string>

#include "common.h"
#include "crmap/errors.h"
#include "crmap/eval/scenario.h"

namespace crmap_cli {

namespace {

using nlohmann::json;

// The plotting script (matplotlib): $CRMAP_PLOT_SCRIPT, else installed beside the tool
// (<prefix>/share/crmap/plots.py), else the source tree's.
std::string plot_script() {
    const char* env = std::getenv("CRMAP_PLOT_SCRIPT");
    if (env && *env) return env;
    char exe[4096];
    const ssize_t n = ::readlink("/proc/self/exe", exe, sizeof exe - 1);
    if (n > 0) {
        std::string dir(exe, std::size_t(n));
        dir = dir.substr(0, dir.find_last_of('/'));
        const std::string installed = dir + "/../share/crmap/plots.py";
        struct stat st;
        if (::stat(installed.c_str(), &st) == 0) return installed;
    }
    return CRMAP_SOURCE_PLOT_SCRIPT;
}

// Runs `python plots.py result.json out_dir`; the script prints the files it wrote.
void make_plots(const std::string& json_path, const std::string& out_dir) {
    const char* env = std::getenv("CRMAP_PYTHON");
    const std::string python = (env && *env) ? env : CRMAP_PYTHON_EXECUTABLE;
    const std::string script = plot_script();
    std::fflush(stdout);
    const pid_t pid = ::fork();
    if (pid < 0) throw crmap::IoError("plots: cannot start " + python);
    if (pid == 0) {
        const char* argv[] = {python.c_str(), script.c_str(), json_path.c_str(), out_dir.c_str(), nullptr};
        ::execv(python.c_str(), const_cast<char* const*>(argv));
        std::fprintf(stderr, "crmap: plots: cannot run %s\n", python.c_str());
        ::_exit(127);
    }
    int status = 0;
    if (::waitpid(pid, &status, 0) < 0 || !WIFEXITED(status) || WEXITSTATUS(status) != 0)
        throw crmap::IoError("plots: " + python + " " + script + " failed (it needs python3-matplotlib; --no-plots skips the plots)");
}

void print_summary(const json& r) {
    std::printf("%s, sigma = %.2f voxels (%.3f m), %d scans, %zu voxels compared\n\n", std::string(r["scenario"]).c_str(),
                double(r["sigma_voxels"]), double(r["sigma_m"]), int(r["scans"]), std::size_t(r["voxels_compared"]));
    std::printf("| map | MAE | Pearson r(abs e, std) | Ic(1) | Ic(1) where unknown | Ic(2) | wrong calls | unknown | seconds |\n"
                "|---|---|---|---|---|---|---|---|---|\n");
    const std::pair<const char*, const char*> maps[] = {{"crm", "CRM"}, {"logodds", "OctoMap (default model)"},
                                                        {"logodds_ramp", "log-odds ramp"}};
    for (const auto& [k, name] : maps) {
        const std::string key = k;
        const json& c = r["confusion"][key];
        std::printf("| %s | %.4f | %.3f | %.1f | %.1f | %.1f | %.4f | %.4f | %.2f |\n", name, double(r["mae_" + key]),
                    double(r["pearson_" + key]), double(r["ic1_" + key]), double(c["ic1_by_state"][0]), double(r["ic2_" + key]),
                    double(c["wrong_call_rate"]), double(c["unknown_rate"]), double(r["seconds_" + key]));
    }
    std::printf("\nCRM with σ scaled by 0.5/σ_prior = %.3f (crm.md §5, the footing of a Bernoulli std): Ic(1) %.1f, Ic(2) %.1f\n",
                double(r["crm_std_scale"]), double(r["ic1_crm_scaled_std"]), double(r["ic2_crm_scaled_std"]));
    const json& o = r["observable"];
    std::printf("\nOver the %zu observable voxels (free, or occupied with a free face neighbour):\n\n"
                "| map | MAE | Pearson r(abs e, std) | Ic(1) | Ic(2) |\n|---|---|---|---|---|\n", std::size_t(o["voxels"]));
    for (const auto& [k, name] : maps) {
        const std::string key = k;
        std::printf("| %s | %.4f | %.3f | %.1f | %.1f |\n", name, double(o["mae_" + key]), double(o["pearson_" + key]),
                    double(o["ic1_" + key]), double(o["ic2_" + key]));
    }
}

void print_real(const json& r) {
    std::printf("Ray consistency of held-out real data (crm.md §6), the same rays into every map:\n\n"
                "| data | held-out rays | CRM | CRM, log-odds decision rule | OctoMap (default model) | log-odds ramp |\n"
                "|---|---|---|---|---|---|\n");
    auto row = [](const std::string& name, const json& e) {
        std::printf("| %s | %zu | %.4f | %.4f | %.4f | %.4f |\n", name.c_str(), std::size_t(e["held_out_rays"]),
                    double(e["ray_consistency_crm"]), double(e["ray_consistency_crm_logodds_rule"]), double(e["ray_consistency_logodds"]),
                    double(e["ray_consistency_logodds_ramp"]));
    };
    if (r.contains("tum")) row("TUM fr2/pioneer, 10th frame (0.05 m)", r["tum"]);
    if (r.contains("middlebury"))
        for (const char* n : {"Adirondack", "Motorcycle", "Piano"}) row(std::string("Middlebury ") + n + ", odd pixels (0.02 m)", r["middlebury"][n]);
    if (r.contains("hku")) row("HKU keyframes 60-69 (0.2 m)", r["hku"]);
}

}  // namespace

int run_eval(const EvalOptions& opt) {
    if (opt.scenario == "real") {
        const json result = json::parse(crmap::eval::run_real_data(resolve_data_dir(opt.data_dir), opt.real_sets, opt.crm_settings()));
        const std::string out_dir = !opt.out_dir.empty() ? opt.out_dir : opt.json ? std::string() : "crmap-eval-real";
        if (!out_dir.empty()) {
            ::mkdir(out_dir.c_str(), 0755);
            if (!is_dir(out_dir)) throw crmap::IoError(out_dir + ": cannot create the output folder");
            write_file_atomic(out_dir + "/real.json", result.dump(1) + "\n");
        }
        if (opt.json)
            std::printf("%s\n", result.dump().c_str());
        else
            print_real(result);
        return 0;
    }
    crmap::eval::ScenarioOptions so;
    so.name = opt.scenario == "sweep" ? "default" : opt.scenario;
    so.voxel_size_m = opt.voxel_size_m;
    so.sigma_voxels = opt.sigma_voxels;
    so.rounds = opt.rounds;
    so.seed = opt.seed;
    so.crm = opt.crm_settings();
    so.validate();
    const bool sweep = opt.scenario == "sweep";
    const std::string text = sweep ? crmap::eval::run_sweep(so, opt.sweep_sigmas) : crmap::eval::run_scenario(so);
    const json result = json::parse(text);

    const std::string out_dir = !opt.out_dir.empty() ? opt.out_dir : opt.json ? std::string() : "crmap-eval-" + opt.scenario;
    if (!out_dir.empty()) {
        ::mkdir(out_dir.c_str(), 0755);
        if (!is_dir(out_dir)) throw crmap::IoError(out_dir + ": cannot create the output folder");
        const std::string json_path = out_dir + (sweep ? "/sweep.json" : "/result.json");
        write_file_atomic(json_path, result.dump(1) + "\n");
        if (opt.plots) make_plots(json_path, out_dir);
    }
    if (opt.json) {
        std::printf("%s\n", result.dump().c_str());
    } else if (sweep) {
        std::printf("%s", std::string(result["markdown"]).c_str());
    } else {
        print_summary(result);
    }
    return 0;
}

}  // namespace crmap_cli
