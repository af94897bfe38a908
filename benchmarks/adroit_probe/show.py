import sys, json
for l in sys.stdin:
    try:
        r = json.loads(l)
        print(r["tag"], r["seed"], "ret", round(r["ret"], 1), "score", round(r["score"], 2),
              "succ_frac", round(r["succ_frac"], 2), "any", r["succ_any"], "s/step", round(r["s_per_step"], 4))
    except Exception:
        if "Warn" not in l and "reproducib" not in l: print(l.rstrip()[:200])
