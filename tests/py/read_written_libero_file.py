import sys, json, h5py
with h5py.File(sys.argv[1], 'r') as f:
    d = f['data']
    info = json.loads(d.attrs['problem_info'])
    o = d['demo_2/obs']
    print(json.dumps([sorted(d.keys()), info['language_instruction'], list(o['agentview_rgb'].shape),
                      str(o['agentview_rgb'].dtype), list(o['ee_ori'].shape),
                      o['gripper_states'][9].tolist(), int(d['demo_1/dones'][...].sum()),
                      'agentview' in d['demo_0'].attrs['model_file']]))
