-- wrk script: POST /cmm/estimate with N = 16 vehicles (benches/estimate_body.lua), as used by
-- benches/load.sh (run from the repository root).
wrk.method = "POST"
wrk.headers["Content-Type"] = "application/json"
wrk.body = dofile("benches/estimate_body.lua")

local statuses = {}
response = function(status, headers, body)
  statuses[status] = (statuses[status] or 0) + 1
end
