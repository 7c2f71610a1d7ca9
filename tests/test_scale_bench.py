"""benchmarks.scale_bench: the cost model's rows and the docs block drawn from them."""
import torch

from benchmarks import scale_bench


def test_precisions_of_a_case_share_their_flops_and_the_block_gives_their_ratio():
    rows = scale_bench.measure(2, "itd3", [torch.float32, torch.bfloat16], updates=2,
                               peaks={"float32": 50.0, "bfloat16": 200.0})
    fp32, bf16 = rows
    assert (fp32["precision"], bf16["precision"]) == ("float32", "bfloat16")
    assert fp32["gflop"] == bf16["gflop"] > 0 and fp32["ms"] > 0 and bf16["ms"] > 0
    # the share of peak is against each precision's own peak
    assert abs(fp32["peak_share"] * 50.0 * fp32["ms"] - bf16["peak_share"] * 200.0 * bf16["ms"]) \
        < 1e-6 * fp32["peak_share"] * 50.0 * fp32["ms"]
    record = {"rows": rows, "pairs": [], "peak_gflops": {"float32": 50.0, "bfloat16": 200.0},
              "machine": {"cpu": "test", "capability": "x", "torch": torch.__version__,
                          "commit": "0" * 40, "dirty": False, "native_bfloat16": True}}
    block = scale_bench.docs_block(record)
    lines = [line for line in block.splitlines() if line.startswith("| 2 | itd3 |")]
    assert lines[0].split(" | ")[5] == "-"
    assert lines[1].split(" | ")[5] == f"{fp32['ms'] / bf16['ms']:.2f}"


def test_agent_rows_rows_are_timed_beside_every_row_and_the_block_gives_their_ratio():
    from benchmarks import agent_rows_bench

    rows = agent_rows_bench.measure(2, "itd3", fractions=(0.5, 0.25), rounds=1)
    assert [r["agent_rows"] for r in rows] == [None, 256, 128]  # batch_size 256 x 2 agents
    assert [r["rows_share"] for r in rows] == [1.0, 0.5, 0.25]
    assert rows[0]["speedup"] == 1.0 and all(r["ms"] > 0 for r in rows)
    record = {"command": "c", "rows": rows,
              "machine": {"cpu": "test", "torch": torch.__version__, "commit": "0" * 40,
                          "dirty": False}}
    line = agent_rows_bench.docs_block(record).splitlines()[-1].split(" | ")
    assert line[3] == "128" and line[-1] == f"{rows[2]['speedup']:.2f} |"


def test_the_frozen_cache_rows_time_both_trainers_and_the_block_gives_their_ratio():
    from benchmarks import frozen_cache_bench

    row = frozen_cache_bench.measure(2, "emfac_wo_emf", rounds=1)
    assert row["scored_ms"] > 0 and row["cached_ms"] > 0
    assert abs(row["speedup"] - row["scored_ms"] / row["cached_ms"]) < 1e-9
    record = {"command": "c", "rows": [row],
              "machine": {"cpu": "test", "torch": torch.__version__, "commit": "0" * 40,
                          "dirty": False}}
    line = frozen_cache_bench.docs_block(record).splitlines()[-1]
    assert line.startswith("| 2 | emfac_wo_emf | float32 |")
    assert line.endswith(f"| {row['speedup']:.2f}x |")
