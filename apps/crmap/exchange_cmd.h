// crmap exchange-sim: K virtual robots share map deltas over simulated lossy radio links
// (crmap::bench::run_exchange_sim); this registers the command and prints its results.
#pragma once

#include "common.h"

namespace crmap_cli {

/// Registers `crmap exchange-sim` and its options on `app`. Its options' defaults are those of
/// crmap::bench::ExchangeSimOptions.
Command add_exchange_sim_command(CLI::App& app);

}  // namespace crmap_cli
