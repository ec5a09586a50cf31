-- wrk script: POST /queries with operator text, cycling through the bodies in
-- $T2G_LOAD_BODIES (one JSON body per line). wrk itself reports non-2xx answers.
local bodies = {}
local counter = 0

function init(args)
  local path = os.getenv("T2G_LOAD_BODIES")
  for line in io.lines(path) do
    bodies[#bodies + 1] = line
  end
end

function request()
  counter = counter + 1
  local body = bodies[(counter % #bodies) + 1]
  return wrk.format("POST", "/queries", {["Content-Type"] = "application/json"}, body)
end
