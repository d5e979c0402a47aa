"""The paper's reference figures for every method (Tables 1 and 2 of the MSTT paper):
env -> method -> target -> column title -> figure, as printed there (mean ± std over 100 trials).

Kept here until the worlds move into ``sim_client/worlds/<name>/`` (house issue #10); then each
world's ``World.paper`` mapping holds its own table and this module goes away.
"""
from __future__ import annotations

PAPER = {
    "maze2d": {
        "bc": {"T1": {"Return": "0.0±0.0", "Steps": "350.0±0.0", "Goal": "0%"},
               "T2": {"Return": "0.19±1.89", "Steps": "349.8±1.98", "Goal": "1%"},
               "T3": {"Return": "8.44±12.84", "Steps": "310.85±57.89", "Goal": "32%"},
               "Avg": {"Return": "2.87", "Steps": "336.88", "Goal": "11%"}},
        "diffuser": {"T1": {"Return": "83.5±50.78", "Steps": "280.65±42.17", "Goal": "73%"},
                     "T2": {"Return": "15.86±39.31", "Steps": "336.7±32.96", "Goal": "14%"},
                     "T3": {"Return": "0.0±0.0", "Steps": "350.0±0.0", "Goal": "0%"},
                     "Avg": {"Return": "33.12", "Steps": "322.45", "Goal": "29%"}},
        "diffuser_t": {"T1": {"Return": "107.36±27.41", "Steps": "162.84±27.02", "Goal": "99%"},
                       "T2": {"Return": "36.05±42.49", "Steps": "298.54±66.76", "Goal": "44%"},
                       "T3": {"Return": "27.94±22.04", "Steps": "259.44±63.34", "Goal": "73%"},
                       "Avg": {"Return": "57.11", "Steps": "240.27", "Goal": "72%"}},
        "bc_ta": {"T1": {"Return": "57.76±18.24", "Steps": "157.49±15.61", "Goal": "99%"},
                  "T2": {"Return": "19.32±7.11", "Steps": "187.37±57.37", "Goal": "93%"},
                  "T3": {"Return": "22.94±21.73", "Steps": "280.29±64.85", "Goal": "54%"},
                  "Avg": {"Return": "33.34", "Steps": "208.38", "Goal": "82%"}},
        "dara": {"T1": {"Return": "39.13±31.93", "Steps": "310.87±31.93", "Goal": "65%"},
                 "T2": {"Return": "63.67±22.20", "Steps": "286.33±22.20", "Goal": "93%"},
                 "T3": {"Return": "61.83±37.60", "Steps": "288.17±37.60", "Goal": "78%"},
                 "Avg": {"Return": "54.87", "Steps": "295.12", "Goal": "78.66%"}},
        "mstt": {"T1": {"Return": "163.97±67.11", "Steps": "186.92±66.85", "Goal": "89%"},
                 "T2": {"Return": "145.51±50.93", "Steps": "211.01±46.74", "Goal": "95%"},
                 "T3": {"Return": "111.59±34.74", "Steps": "249.33±35.02", "Goal": "99%"},
                 "Avg": {"Return": "140.35", "Steps": "215.75", "Goal": "94.33%"}},
    },
    # Table 2 prints Cost as a negative number (a penalty) for the methods that enter the box
    "fetch": {
        "bc": {"Target": {"Return": "-50.0±0.0", "Cost": "0.0±0.0", "Goal": "0%", "Failure": "0%"}},
        "diffuser": {"Target": {"Return": "-46.95±3.12", "Cost": "-200.0±206.51", "Goal": "99%", "Failure": "61%"}},
        "diffuser_t": {"Target": {"Return": "-30.85±11.44", "Cost": "-112.0±99.02", "Goal": "50%", "Failure": "66%"}},
        "bc_ta": {"Target": {"Return": "-50.0±0.0", "Cost": "0.0±0.0", "Goal": "0%", "Failure": "0%"}},
        "dara": {"Target": {"Return": "-49.64±0.75", "Cost": "-208±85.65", "Goal": "23%", "Failure": "93%"}},
        "mstt": {"Target": {"Return": "-37.26±7.43", "Cost": "0.0±0.0", "Goal": "88%", "Failure": "0%"}},
    },
}
# the paper's column order
METHOD_ORDER = ("bc", "diffuser", "diffuser_t", "bc_ta", "dara", "mstt")
METHOD_TITLES = {"bc": "BC", "diffuser": "Diffuser", "diffuser_t": "Diffuser_t", "bc_ta": "BC_ta", "dara": "DARA",
                 "mstt": "MSTT"}
# methods whose artifacts are trained per target (they use target information)
PER_TARGET = ("diffuser_t", "bc_ta", "dara")
