-- wrk script of deploy/local-cluster.sh: a fixed rotation of requests through the balancer,
-- and one parseable result line. Per 100 requests: 40 GET /accuracy (8 places in the
-- coverage box, so after the first round each replica answers them from its cache), 40 POST
-- /cmm/estimate (N = 16), 19 GET /healthz and 1 GET /accuracy/map (GeoJSON, Monday 08:30,
-- 4 cells of 2 km, K = 8: about 50 ms of compute, done afresh every time).

local estimate_body = dofile("benches/estimate_body.lua")

local rotation = {}

function init(args)
  local json = { ["Content-Type"] = "application/json" }
  for i = 0, 99 do
    local r = i % 20
    if i == 99 then
      rotation[#rotation + 1] = wrk.format("GET",
        "/accuracy/map?time=2013-04-15T08:30:00-04:00&bbox=-83.76,42.27,-83.72,42.29&cell_m=2000&k=8&format=geojson")
    elseif r < 8 then
      local lat = 42.24 + 0.01 * r
      rotation[#rotation + 1] = wrk.format("GET", string.format(
        "/accuracy?lat=%.4f&lon=-83.7430&time=2013-04-15T08:30:00-04:00", lat))
    elseif r < 16 then
      rotation[#rotation + 1] = wrk.format("POST", "/cmm/estimate", json, estimate_body)
    else
      rotation[#rotation + 1] = wrk.format("GET", "/healthz")
    end
  end
end

local threads = {}
function setup(thread)
  threads[#threads + 1] = thread
end

-- Per thread: count of each non-2xx status (collected by done()).
failures = {}
function response(status, headers, body)
  if status < 200 or status > 299 then
    failures[status] = (failures[status] or 0) + 1
  end
end

local counter = 0
function request()
  counter = counter + 1
  return rotation[(counter % #rotation) + 1]
end

function done(summary, latency, requests)
  local e = summary.errors
  local failed = e.connect + e.read + e.write + e.status + e.timeout
  local by_status = {}
  for _, thread in ipairs(threads) do
    for status, count in pairs(thread:get("failures") or {}) do
      by_status[status] = (by_status[status] or 0) + count
    end
  end
  local codes = {}
  for status, count in pairs(by_status) do
    codes[#codes + 1] = string.format("%d:%d", status, count)
  end
  table.sort(codes)
  io.write(string.format(
    "result requests=%d failed=%d status=%d connect=%d read=%d write=%d timeout=%d p50_ms=%.2f p99_ms=%.2f max_ms=%.2f rps=%.0f codes=%s\n",
    summary.requests, failed, e.status, e.connect, e.read, e.write, e.timeout,
    latency:percentile(50) / 1000, latency:percentile(99) / 1000, latency.max / 1000,
    summary.requests / (summary.duration / 1e6),
    #codes > 0 and table.concat(codes, ",") or "none"))
end
