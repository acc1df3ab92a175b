% The controller step of docs/export-format.md in Octave/MATLAB, from an ajcli export MAT file.
% Usage: octave-cli export_step.m MATFILE GEAR_INDEX MEASUREMENTS OUT
% Reads the measurements (one per line), runs scenario 1 of gear GEAR_INDEX (1-based position in gears)
% from rest and writes the EM commands (one per line, 17 digits).
args = argv();
s = load(args{1});
g = s.gears(str2double(args{2}));
y = dlmread(args{3});
sc = g.scenarios(1);
P = s.dimensions.plan_length;
u0 = sc.ice_torque_before;
xi = u0 * g.equilibrium(:);
hi = u0 * ones(s.dimensions.ice_history, 1);
he = zeros(s.dimensions.em_history, 1);
w = g.history_ice * hi;
last = numel(sc.ice_torque);
u = zeros(numel(y), 1);
for k = 0:numel(y) - 1
  j = k - sc.start_sample;
  if j < 0
    p = u0 * ones(P, 1);
    r = sc.reference_before;
  else
    p = sc.ice_torque(min(j + (1:P), last));
    p = p(:);
    r = sc.reference(min(j + 1, last));
  end
  xp = g.e_horizon * xi + w + g.plan_matrix * p;
  uk = min(max(g.gain * (r - g.c(:)' * xp), -g.em_limit), g.em_limit);
  hi = [p(1); hi(1:end - 1)];
  he = [uk; he(1:end - 1)];
  gg = hi(g.ice_n + 2) * g.ice_before(:) + hi(g.ice_n + 1) * g.ice_after(:) ...
       + he(g.em_n + 2) * g.em_before(:) + he(g.em_n + 1) * g.em_after(:);
  innovation = y(k + 1) - g.c(:)' * xi;
  xi = g.ad * xi + gg + innovation * g.observer_gain(:);
  w = g.ad * w + p(1) * g.ice_step(:) + uk * g.em_step(:) - g.e_horizon * gg;
  u(k + 1) = uk;
end
dlmwrite(args{4}, u, 'precision', 17);
